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
    terrain: random
    terrain_seed: 0
return_mean: -91.48154334523046
return_std: 3.761143416023007
return_min: -106.89212665590458
return_max: -82.43001573660877
length_mean: 355.79
episodes: 100
success_rate: 0.0
