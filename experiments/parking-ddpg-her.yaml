description: Report 002's DDPG on parking-v0 (200-step episodes, no walls) - actor/critic 512-256, OU exploration noise, HER
env:
  id: parking-v0
  parking:
    walls: false
    episode_steps: 200
algo:
  name: td3
  # DDPG is TD3 with one critic, no policy delay and no target smoothing
  n_critics: 1
  policy_delay: 1
  target_noise: 0.0
  exploration: ou
  exploration_sigma: 0.2
  ou_theta: 0.15
  hidden_sizes: [512, 256]
  gamma: 0.95
  tau: 0.05
  lr_actor: 1.0e-3
  lr_critic: 1.0e-3
  batch_size: 256
  learning_starts: 1000
  actor_keys: [observation, desired_goal]
  critic_keys: [observation, desired_goal]
buffer:
  capacity: 1000000
  her_strategy: future
  her_k: 4
run:
  total_steps: 100000
  eval_every: 10000
  eval_episodes: 100
  checkpoint_every: 20000
