description: Report 002's DDPG on parking-v0 with Gaussian instead of Ornstein-Uhlenbeck exploration noise (sigma 0.1)
extends: report002-ddpg
algo:
  exploration: gaussian
  exploration_sigma: 0.1
