description: Report 001's 3D biped on MuJoCo - TD3 (twin critics, smoothing 0.2 clip 0.5, delay 2, Gaussian noise 0.1) with biped3d's networks, batch, replay and schedule
env:
  id: softac/Biped3D-v0
  biped3d:
    episode_steps: 2500
    terminate_on_fall: true    # as biped3d: a fall ends the episode
algo:
  name: td3
  lr_actor: 3.0e-4
  lr_critic: 3.0e-4
  gamma: 0.99
  tau: 0.005
  batch_size: 256
  hidden_sizes: [256, 256]
  learning_starts: 10000
  n_critics: 2
  policy_delay: 2
  target_noise: 0.2
  target_noise_clip: 0.5
  exploration: gaussian
  exploration_sigma: 0.1
buffer:
  capacity: 1000000
  save_with_checkpoint: true
run:
  total_steps: 1000000
  eval_every: 25000
  eval_episodes: 10
  checkpoint_every: 50000
  log_every: 5000
