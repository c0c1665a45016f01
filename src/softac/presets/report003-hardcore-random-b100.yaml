description: Report 003 - learned-alpha SAC on BipedalWalkerHardcore-v3, refined reward, a new random terrain each episode, batch 100
env:
  id: BipedalWalkerHardcore-v3
  bipedal: {refined_reward: true, terrain: random}
algo:
  name: sac
  learn_alpha: true
  batch_size: 100
  hidden_sizes: [256, 256]
  learning_starts: 10000
run:
  total_steps: 2000000
  eval_every: 50000
  eval_episodes: 10
  checkpoint_every: 100000
