step: 30000
return_mean: -87.70316172870807
return_std: 1.892427468027795
return_min: -89.17812195420265
return_max: -82.48239320842549
length_mean: 152.6
episodes: 10
success_rate: 0.0
seeds:
- 1000000
- 1000009
