step: 20000
return_mean: -76.74731813711114
return_std: 9.941647980424205
return_min: -96.79677654360421
return_max: -67.67929794592783
length_mean: 2000.0
episodes: 10
success_rate: 0.0
seeds:
- 1000000
- 1000009
