description: Report 000 figure 10 - symmetric, asymmetric and DINO-asymmetric SAC on softac/Racing-v0 x 3 seeds (bench/report000_racing.py runs them all; softac train runs the asymmetric agent)
extends: racing-asymmetric
experiment:
  # agent name -> preset; every run is the preset with run.seed set (and the overrides below)
  agents:
    symmetric: racing-symmetric
    asymmetric: racing-asymmetric
    dino-asymmetric: racing-dino-asymmetric
  seeds: [0, 1, 2]
  # key=value overrides for every run (the command line adds more), e.g. env.kwargs.vit_path=/models/dino-vits16
  overrides: [run.total_steps=250000]
  # after training: the deterministic policy scored by CarRacing-v3's own rules (env.kwargs.rules=carracing)
  score_episodes: 5
  out_dir: runs/report000-racing
