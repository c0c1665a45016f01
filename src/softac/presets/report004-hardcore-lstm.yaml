description: Report 004 experiment 2 on BipedalWalkerHardcore-v3 - SAC v2 with LSTM actor and critics (table 1's settings, 32 windows of 64 steps per update), seed 42
# As a single run this file is the LSTM SAC v2. `softac compare report004-hardcore-lstm` is report 004's
# experiment 2: the LSTM against the MLP SAC v2 and v1 of report004-hardcore, at equal steps, in one table and plot.
extends: report004-hardcore
algo:
  memory: lstm
  memory_hidden: 128
  memory_inputs: [obs, action]
  sequence_length: 64
  burn_in: 0
  batch_size: 32
compare:
  seeds: [42]                        # report 004 seeds every run with 42
  out_dir: runs/report004-hardcore-lstm
  overrides:
    buffer.save_with_checkpoint: true  # a multi-hour run resumes exactly, on another machine too
  learners:
    sac-v1: {preset: report004-hardcore, overrides: {algo.learn_alpha: false, algo.alpha: 0.2}}
    sac-v2: {preset: report004-hardcore}
    sac-v2-lstm: {preset: report004-hardcore-lstm}
