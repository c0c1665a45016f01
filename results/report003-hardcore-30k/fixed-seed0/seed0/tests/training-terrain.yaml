test:
  overrides: {}
  episodes: 100
  seed: 10000000
  stochastic: false
step: 30000
env:
  id: BipedalWalkerHardcore-v3
  bipedal:
    refined_reward: true
    terrain: fixed
    terrain_seed: 0
return_mean: -97.63310361829586
return_std: 4.164133328336358
return_min: -102.14485775213689
return_max: -93.78978258790448
length_mean: 112.12
episodes: 100
success_rate: 0.0
