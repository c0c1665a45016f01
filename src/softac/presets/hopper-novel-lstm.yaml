description: HopperNoVel - recurrent SAC (separate LSTMs, previous action and reward read, windows of 64) on Hopper-v5 with every velocity masked
extends: hopper-novel
algo:
  memory: lstm
  memory_hidden: 128
  memory_inputs: [obs, action, reward]
  sequence_length: 64
  batch_size: 32
