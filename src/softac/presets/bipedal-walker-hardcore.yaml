description: SAC on BipedalWalkerHardcore-v3 (stumps, pits, stairs), bipedal-walker's settings with a longer run
extends: bipedal-walker
env:
  id: BipedalWalkerHardcore-v3
buffer:
  capacity: 1000000
run:
  total_steps: 3000000
  eval_every: 50000
  checkpoint_every: 100000
