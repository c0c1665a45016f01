description: PendulumNoVel - recurrent SAC (separate LSTMs for actor and critics, Ni et al. 2022) on Pendulum-v1 without the angular velocity
# Windows of 64 steps from a zero state, 32 windows per update (2048 transitions), the previous action beside the
# observation. Goal (issue 23): 20-episode deterministic eval >= -200 by 50k steps, mean of 3 seeds.
extends: pendulum-novel
algo:
  memory: lstm
  memory_hidden: 128
  memory_inputs: [obs, action]
  sequence_length: 64
  batch_size: 32
  hidden_sizes: [256, 256]
