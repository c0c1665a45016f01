description: SAC+HER on highway-env parking-v0 without walls (report 002's task); BENCHMARKS target 95% eval success by 50k steps
env:
  id: parking-v0
  parking:
    walls: false
    episode_steps: 100
algo:
  name: sac
  gamma: 0.95
  tau: 0.05
  lr_actor: 1.0e-3
  lr_critic: 1.0e-3
  lr_alpha: 1.0e-3
  batch_size: 256
  hidden_sizes: [256, 256]
  learning_starts: 1000
  actor_keys: [observation, desired_goal]
  critic_keys: [observation, desired_goal]
buffer:
  capacity: 1000000
  her_strategy: future
  her_k: 4
run:
  total_steps: 50000
  eval_every: 5000
  eval_episodes: 100
  checkpoint_every: 10000
  threads: 1
