step: 10000
return_mean: -90.20524749679025
return_std: 42.66231555382113
return_min: -111.5364041980356
return_max: -4.85032535623759
length_mean: 467.2
episodes: 10
success_rate: 0.0
seeds:
- 1000000
- 1000009
