description: Report 004 experiment 3 cut to what a 2-core CPU finishes in an hour - its search space at 256 hidden units, 8 trials of 50k steps, table 1 as trial 0
# The full sweep (report004-sweep: 30 trials of 200k steps, [256, 256] or [512, 512]) is days on 2 cores: a 512-wide
# SAC v2 trains at 12-16 env steps/s there. This one keeps report 004's keys and ranges but the hidden size
# ([256, 256]), so table 1 enters as lr 3e-4, gamma 0.99, tau 0.002, target entropy -4, batch 512 at 256 units.
# 50k steps is early for BipedalWalker on its raw reward: the objective ranks how fast a setting starts to walk.
extends: report004-sweep.yaml
run:
  total_steps: 50000
  eval_every: 10000
  checkpoint_every: 10000
  log_every: 5000
sweep:
  space:
    algo.hidden_sizes: {choice: [[256, 256]]}
  start_with:
    - {algo.lr_actor: 3.0e-4, algo.gamma: 0.99, algo.tau: 0.002, algo.target_entropy: -4.0, algo.batch_size: 512,
       algo.hidden_sizes: [256, 256]}
  n_trials: 8
  startup_trials: 4
  pruner: {name: median, startup_trials: 3}
  out_dir: runs/report004-sweep-cpu
