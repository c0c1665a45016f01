description: Report 001 - SAC with learned alpha (target entropy -dim(A)) on BipedalWalker-v3, otherwise as report001-sac-fixed
extends: report001-sac-fixed
algo:
  learn_alpha: true
  lr_alpha: 1.0e-3
