description: Report 001 - DDPG on BipedalWalker-v3 (2x512, batch 64, lrs 1e-3/2e-3, polyak 0.995, Gaussian noise sigma 0.1)
env:
  id: BipedalWalker-v3
algo:
  name: td3
  # DDPG is TD3 with one critic, no target policy smoothing and no policy delay.
  n_critics: 1
  policy_delay: 1
  target_noise: 0.0
  hidden_sizes: [512, 512]
  batch_size: 64
  gamma: 0.99
  lr_actor: 1.0e-3
  lr_critic: 2.0e-3
  tau: 0.005
  exploration: gaussian
  exploration_sigma: 0.1
  learning_starts: 10000
run:
  total_steps: 300000
  eval_every: 10000
