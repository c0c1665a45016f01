description: Report 004 table 1 (walker) - SAC v2, lr 3e-4, gamma 0.99, tau 0.002, target entropy -4, batch 512, 512 hidden, seed 42
env:
  id: BipedalWalker-v3
algo:
  name: sac
  lr_actor: 3.0e-4
  lr_critic: 3.0e-4
  lr_alpha: 3.0e-4
  gamma: 0.99
  tau: 0.002
  target_entropy: -4.0
  batch_size: 512
  hidden_sizes: [512, 512]
  activation: relu
  learn_alpha: true
  learning_starts: 10000
buffer:
  capacity: 1000000
run:
  seed: 42
  total_steps: 1000000
  eval_every: 25000
  checkpoint_every: 100000
