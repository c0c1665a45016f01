description: Linear SARSA on MountainCarContinuous-v0 (8x8 bins, controls -1/+1), reaches the flag within 10k steps
env:
  id: MountainCarContinuous-v0
algo:
  name: sarsa
  bins: 8
  action_bins: 2
  lr: 0.2
  # Each push costs 0.1, so Q = 0 is optimistic and drives systematic exploration; epsilon stays small.
  init_q: 0.0
  epsilon_start: 0.1
  epsilon_end: 0.0
  epsilon_decay_steps: 30000
run:
  total_steps: 30000
  eval_every: 5000
  eval_episodes: 5
  checkpoint_every: 10000
