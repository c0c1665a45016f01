description: "HopperNoVel - SAC (MLP) on Hopper-v5 with every velocity masked (qpos[1:] kept: the height and 4 angles), pomdp-baselines' Hopper-P"
extends: pendulum
env:
  id: Hopper-v5
  pomdp:
    mask: velocities
algo:
  learning_starts: 10000
  lr_actor: 3.0e-4
  lr_critic: 3.0e-4
  lr_alpha: 3.0e-4
run:
  total_steps: 1000000
  eval_every: 10000
  eval_episodes: 10
  checkpoint_every: 50000
buffer:
  save_with_checkpoint: true
compare:
  seeds: [0, 1, 2]
  out_dir: runs/hopper-novel
  learners:
    sac-mlp: {preset: hopper-novel}
    sac-lstm: {preset: hopper-novel-lstm}
