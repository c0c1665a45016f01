description: PPO on InvertedPendulum-v5, balances for the full 1000 steps after ~12k env steps
env:
  id: InvertedPendulum-v5
algo:
  name: ppo
  hidden_sizes: [64, 64]
  n_steps: 1024
  batch_size: 64
run:
  total_steps: 20000
  eval_every: 4096
  eval_episodes: 5
  checkpoint_every: 10000
