description: Report 001 - SAC with fixed alpha 0.01 on BipedalWalker-v3 (2x512, batch 64, lrs 1e-3/2e-3, polyak 0.995)
env:
  id: BipedalWalker-v3
algo:
  name: sac
  hidden_sizes: [512, 512]
  batch_size: 64
  gamma: 0.99
  lr_actor: 1.0e-3
  lr_critic: 2.0e-3
  tau: 0.005
  alpha: 0.01
  learn_alpha: false
  log_std_min: -20.0
  log_std_max: 2.0
  aggregation: min
  learning_starts: 10000
run:
  total_steps: 300000
  eval_every: 10000
