description: Report 004 on BipedalWalkerHardcore-v3 - SAC v1 (fixed alpha 0.2) vs SAC v2 (learned alpha, table 1 - lr 3e-4, gamma 0.99, tau 0.002, target entropy -2, batch 300, 512 hidden), equal steps, seed 42
# As a single run (`softac train report004-hardcore`) this file is SAC v2 with table 1's Hardcore settings;
# `softac compare report004-hardcore` runs report 004's experiment 1 on Hardcore from it.
extends: report004-walker
env:
  id: BipedalWalkerHardcore-v3
algo:
  target_entropy: -2.0
  batch_size: 300
run:
  total_steps: 3000000
compare:
  seeds: [42]                        # report 004 seeds every run with 42
  out_dir: runs/report004-hardcore
  overrides:
    buffer.save_with_checkpoint: true  # a multi-hour run resumes exactly, on another machine too (~0.2 GB)
  learners:
    sac-v1: {preset: report004-hardcore, overrides: {algo.learn_alpha: false, algo.alpha: 0.2}}
    sac-v2: {preset: report004-hardcore}
    # report004-hardcore-lstm's compare runs these two beside the recurrent SAC v2 (report 004 experiment 2)
