description: TD3 on Pendulum-v1, learns in ~6k steps (about -150 eval return)
env:
  id: Pendulum-v1
algo:
  name: td3
  hidden_sizes: [64, 64]
  batch_size: 128
  learning_starts: 1000
run:
  total_steps: 10000
  eval_every: 2000
  eval_episodes: 5
  checkpoint_every: 5000
