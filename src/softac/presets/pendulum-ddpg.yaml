description: DDPG (TD3 with one critic, no smoothing, no delay) on Pendulum-v1
extends: pendulum-td3
algo:
  n_critics: 1
  policy_delay: 1
  target_noise: 0.0
