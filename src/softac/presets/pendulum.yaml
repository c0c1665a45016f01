description: Smoke test - SAC on Pendulum-v1, learns in ~10k steps (a few minutes on a laptop CPU)
env:
  id: Pendulum-v1
algo:
  name: sac
  learning_starts: 1000
  batch_size: 256
  hidden_sizes: [256, 256]
  lr_actor: 1.0e-3
  lr_critic: 1.0e-3
  lr_alpha: 1.0e-3
run:
  total_steps: 15000
  eval_every: 2500
  eval_episodes: 5
  checkpoint_every: 5000
