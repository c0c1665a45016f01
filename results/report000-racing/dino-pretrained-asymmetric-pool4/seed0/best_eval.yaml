step: 60000
return_mean: 96.24999999999983
return_std: 39.00143159765545
return_min: 67.95000000000043
return_max: 151.39999999999856
length_mean: 315.0
success_rate: 0.0
carracing_score: 372.94650385149845
episodes: 3
seeds:
- 1000000
- 1000002
