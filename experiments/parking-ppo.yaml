description: Report 002's PPO on parking-v0 (200-step episodes, no walls, no HER) - 512-256 tanh networks, tanh-scaled mean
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
  gamma: 0.95
  n_steps: 512
  batch_size: 128
  n_epochs: 10
  clip_range: 0.2
  lr: 3.0e-4
  actor_keys: [observation, desired_goal]
  critic_keys: [observation, desired_goal]
run:
  total_steps: 100000
  eval_every: 10000
  eval_episodes: 100
  checkpoint_every: 20000
