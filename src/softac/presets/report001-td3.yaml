description: Report 001 - TD3 on BipedalWalker-v3 (twin critics, smoothing 0.2 clip 0.5, delay 2), otherwise as report001-ddpg
extends: report001-ddpg
algo:
  n_critics: 2
  policy_delay: 2
  target_noise: 0.2
  target_noise_clip: 0.5
