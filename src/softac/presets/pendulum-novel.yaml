description: PendulumNoVel - SAC (MLP) on Pendulum-v1 with the angular velocity masked (cos, sin only); the baseline a memory must beat
# The RL Zoo's NoVel convention (env.pomdp.mask: velocities). Issue 23's check: 20-episode deterministic eval at 50k
# steps, 3 seeds; `softac compare pendulum-novel` runs this MLP against pendulum-novel-lstm.
extends: pendulum
env:
  pomdp:
    mask: velocities
run:
  total_steps: 50000
  eval_every: 5000
  eval_episodes: 20
  checkpoint_every: 10000
compare:
  seeds: [0, 1, 2]
  out_dir: runs/pendulum-novel
  learners:
    sac-mlp: {preset: pendulum-novel}
    sac-lstm: {preset: pendulum-novel-lstm}
