description: Report 002's linear SARSA ("feature association") on parking-v0 with walls - one-hot binned ego state, 9 discrete controls
env:
  id: parking-v0
  parking:
    walls: true
    episode_steps: 200
algo:
  name: sarsa
  # The ego kinematics only (x, y, vx, vy, cos h, sin h, scaled by highway-env: 100 m, 5 m/s): like report 002's
  # discretisation it has no goal in the table, so it can learn to avoid the walls but not to park.
  obs_keys: [observation]
  bins: 6
  obs_low: [-0.35, -0.21, -1.0, -1.0, -1.0, -1.0]
  obs_high: [0.35, 0.21, 1.0, 1.0, 1.0, 1.0]
  action_bins: 3
  gamma: 0.95
  lr: 0.1
  epsilon_start: 1.0
  epsilon_end: 0.05
  epsilon_decay_steps: 50000
run:
  total_steps: 100000
  eval_every: 10000
  eval_episodes: 100
  checkpoint_every: 20000
