description: SAC + HER for any goal-conditioned env with compute_reward (env.id=<your GoalEnv>; observation, achieved_goal, desired_goal leaves); softac/PointGoal-v0 by default, 100% success from 2k steps
env:
  id: softac/PointGoal-v0
algo:
  name: sac
  # The goal-task settings of the RL Zoo's HER runs (and the parking presets): a short horizon's gamma, faster
  # targets, 1e-3 everywhere.
  gamma: 0.95
  tau: 0.05
  lr_actor: 1.0e-3
  lr_critic: 1.0e-3
  lr_alpha: 1.0e-3
  batch_size: 256
  hidden_sizes: [256, 256]
  learning_starts: 1000
  # achieved_goal is the relabelling's input, not the networks': they read the state and the goal to reach.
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
