description: Report 004 experiment 1 - SAC v1 (fixed alpha 0.2) with report004-walker's other settings
extends: report004-walker
algo:
  learn_alpha: false
  alpha: 0.2
