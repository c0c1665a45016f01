description: HopperNoVel - recurrent SAC (separate LSTMs of 128, previous action and reward read, 16 windows of 32 steps) on Hopper-v5 with every velocity masked
# 16 windows of 32 steps from a zero state per update (512 transitions) with hopper-novel's 256x256 heads: a quarter
# of the transitions of Ni et al.'s 32 windows of 64, whose update costs ~4x as much on a CPU (bench/recurrent_speed.py
# times that larger batch). `softac compare hopper-novel` runs this against the MLP at equal steps.
extends: hopper-novel
algo:
  memory: lstm
  memory_hidden: 128
  memory_inputs: [obs, action, reward]
  sequence_length: 32
  batch_size: 16
