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
    terrain_seed: 2
return_mean: -113.38880179977045
return_std: 1.9939411900092863
return_min: -115.22911565285176
return_max: -111.16171083413064
length_mean: 60.78
episodes: 100
success_rate: 0.0
