description: Report 002 - feature association (linear SARSA) on parking-v0 - 4 bins over the 6 kinematic features, 3x3 controls
env:
  id: parking-v0
  parking:
    walls: false
    episode_steps: 200
algo:
  name: sarsa
  obs_keys: [observation]
  bins: 4
  # highway-env scales x, y by 1/100 and speeds by 1/5; the lot spans about +-0.35 x +-0.2.
  obs_low: [-0.4, -0.25, -1.0, -1.0, -1.0, -1.0]
  obs_high: [0.4, 0.25, 1.0, 1.0, 1.0, 1.0]
  action_bins: 3
  gamma: 0.95
  lr: 0.1
  epsilon_start: 1.0
  epsilon_end: 0.05
  epsilon_decay_steps: 200000
run:
  total_steps: 500000
  eval_every: 20000
  eval_episodes: 20
