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
    terrain_seed: 0
return_mean: -92.2555174586107
return_std: 9.535372501733193
return_min: -106.1614947472699
return_max: -41.214978124946356
length_mean: 308.67
episodes: 100
success_rate: 0.0
