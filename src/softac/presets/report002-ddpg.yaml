description: Report 002 - DDPG on parking-v0 (actor 512-256 tanh-scaled, critic 512-256, Ornstein-Uhlenbeck noise, 200-step episodes)
env:
  id: parking-v0
  parking:
    walls: false
    episode_steps: 200
algo:
  name: td3
  n_critics: 1
  policy_delay: 1
  target_noise: 0.0
  hidden_sizes: [512, 256]
  batch_size: 256
  gamma: 0.95
  tau: 0.005
  lr_actor: 1.0e-4
  lr_critic: 1.0e-3
  exploration: ou
  exploration_sigma: 0.2
  ou_theta: 0.15
  ou_mu: 0.0
  ou_dt: 1.0e-2
  learning_starts: 1000
  actor_keys: [observation, desired_goal]
  critic_keys: [observation, desired_goal]
run:
  total_steps: 200000
  eval_every: 10000
  eval_episodes: 20
