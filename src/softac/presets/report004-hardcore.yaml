description: Report 004 table 1 (Hardcore) - as report004-walker with target entropy -2 and batch 300
extends: report004-walker
env:
  id: BipedalWalkerHardcore-v3
algo:
  target_entropy: -2.0
  batch_size: 300
run:
  total_steps: 3000000
