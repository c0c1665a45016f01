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
return_mean: -86.83480050039798
return_std: 3.582675885677685
return_min: -99.9537034786772
return_max: -74.55528689082712
length_mean: 174.34
episodes: 100
success_rate: 0.0
