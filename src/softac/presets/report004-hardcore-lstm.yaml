description: Report 004 experiment 2 on BipedalWalkerHardcore-v3 - SAC v2 with LSTM actor and critics (table 1's settings, 32 windows of 64 steps per update), seed 42
# `softac compare report004-hardcore-lstm`: report 004's SAC v1 and v2 (report004-hardcore) and this, at equal steps.
extends: report004-hardcore
algo:
  memory: lstm
  memory_hidden: 128
  memory_inputs: [obs, action]
  sequence_length: 64
  burn_in: 0
  batch_size: 32
compare:
  out_dir: runs/report004-hardcore-lstm
  learners:
    sac-v2-lstm: {preset: report004-hardcore-lstm}
