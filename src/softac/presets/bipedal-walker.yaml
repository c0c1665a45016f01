description: TQC (SAC with truncated quantile critics) and linearly decaying learning rates on BipedalWalker-v3 - ≥ 300 over 100 episodes on the final checkpoint at 300k steps, on each of 5 seeds
# bipedal-walker-sac (constant learning rates, expected-value critics) reaches 300 by ~100k steps on every seed and
# then loses it on some: its final 100-episode scores are in BENCHMARKS.md beside this preset's. Two settings make
# the gait hold to the end of the run:
#  - lr_schedule: linear, the RL Zoo's lin_7.3e-4 (every learning rate falls to 0 at run.total_steps). Alone it lifted
#    seed 1 from 280.6 (80 % success) to 318.3 (96 %), with one eval collapse to 117 on the way.
#  - critic: quantile, TQC (Kuznetsov et al. 2020) with sb3-contrib's 2 critics of 25 quantiles and the top 2 per
#    critic dropped from the target: the truncation tempers the overestimation that precedes each collapse.
# The schedule ends at run.total_steps, so a longer run is a slower decay, not 300k steps and then more.
extends: bipedal-walker-sac
algo:
  critic: quantile
  n_quantiles: 25
  top_quantiles_to_drop: 2
  lr_schedule: linear
run:
  total_steps: 300000
