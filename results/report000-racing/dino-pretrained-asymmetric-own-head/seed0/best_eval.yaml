step: 90000
return_mean: 278.4166666666636
return_std: 2.4543611977230353
return_min: 274.9499999999971
return_max: 280.2999999999968
length_mean: 485.0
episodes: 3
success_rate: 0.0
carracing_score: 895.4513397527012
seeds:
- 1000000
- 1000002
