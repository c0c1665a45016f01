description: Report 002 - PPO on parking-v0 (512-256 tanh layers, tanh-scaled mean, 4 envs, obs and reward normalisation)
env:
  id: parking-v0
  n_envs: 4
  parking:
    walls: false
    episode_steps: 200
algo:
  name: ppo
  hidden_sizes: [512, 256]
  activation: tanh
  tanh_mean: true
  n_steps: 512
  batch_size: 64
  n_epochs: 10
  gamma: 0.95
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  lr: 3.0e-4
  actor_keys: [observation, desired_goal]
  critic_keys: [observation, desired_goal]
run:
  total_steps: 500000
  eval_every: 20000
  eval_episodes: 20
