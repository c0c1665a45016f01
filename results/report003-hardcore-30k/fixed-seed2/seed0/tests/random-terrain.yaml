test:
  overrides:
    env.bipedal.terrain: random
  episodes: 100
  seed: 10000000
  stochastic: false
step: 30000
env:
  id: BipedalWalkerHardcore-v3
  bipedal:
    refined_reward: true
    terrain: random
    terrain_seed: 2
return_mean: -110.64381339687272
return_std: 10.026493540103337
return_min: -123.3313140082173
return_max: -87.21622750442475
length_mean: 91.95
episodes: 100
success_rate: 0.0
