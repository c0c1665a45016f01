description: Report 000's check task - SAC on MuJoCo InvertedDoublePendulum-v5 (maximum return about 9,360)
env:
  id: InvertedDoublePendulum-v5
algo:
  name: sac
  learning_starts: 5000
  batch_size: 256
  hidden_sizes: [256, 256]
run:
  total_steps: 100000
  eval_every: 5000
  eval_episodes: 10
  checkpoint_every: 25000
