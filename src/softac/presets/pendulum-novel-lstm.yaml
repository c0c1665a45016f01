description: PendulumNoVel - recurrent SAC (separate LSTMs for actor and critics, Ni et al. 2022) on Pendulum-v1 without the angular velocity
# 16 windows of 32 steps from a zero state per update (512 transitions), LSTMs of 64 and 128x128 heads, the previous
# action beside the observation: a quarter of the transitions per update of Ni et al.'s 32 windows of 64 with
# 128-wide LSTMs and 256x256 heads, whose 50k steps take hours on a CPU.
# Goal (issue 23): 20-episode deterministic eval >= -200 by 50k steps, mean of 3 seeds.
extends: pendulum-novel
algo:
  memory: lstm
  memory_hidden: 64
  memory_inputs: [obs, action]
  sequence_length: 32
  batch_size: 16
  hidden_sizes: [128, 128]
