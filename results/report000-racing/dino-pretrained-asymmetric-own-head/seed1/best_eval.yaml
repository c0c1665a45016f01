step: 90000
return_mean: 260.83333333333064
return_std: 11.197718021493374
return_min: 244.99999999999804
return_max: 268.99999999999693
length_mean: 500.0
episodes: 3
success_rate: 0.0
carracing_score: 865.5347226882833
seeds:
- 1000001
- 1000003
