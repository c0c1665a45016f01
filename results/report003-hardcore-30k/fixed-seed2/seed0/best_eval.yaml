step: 20000
return_mean: -97.81216327608563
return_std: 0.6627182410098612
return_min: -99.13759975810535
return_max: -97.4808041555807
length_mean: 76.0
episodes: 10
success_rate: 0.0
seeds:
- 1000000
- 1000009
