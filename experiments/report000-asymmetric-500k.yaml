description: Report 000's >= 800 goal for the asymmetric pixel agent - its runs, on to 250k steps (500k frames)
extends: racing-asymmetric
compare:
  seeds: [0, 1, 2]
  # report000-racing's asymmetric runs stop at 150k steps (300k frames); these are the same runs (the same config
  # but run.total_steps and run.threads) to 250k. A copy of a finished 150k run folder, checkpoint and replay
  # included, placed here as asymmetric/seed<N> runs on from where it stopped (`--jobs 1 --seeds N`).
  out_dir: results/report000-asymmetric-500k
  # One run at a time on both cores: two threads make the pixel update ~1.5x faster in wall time (bench/pixel_update.py
  # --threads 2: 30 against 43-46 ms), so a 250k-step run fits ~2.5 h. Two threads sum floats in another order, so
  # a run's first 150k steps match the 150k run's in distribution, not to the last digit.
  overrides: {run.total_steps: 250000, run.threads: 2, buffer.save_with_checkpoint: true}
  learners:
    asymmetric: {preset: racing-asymmetric}
