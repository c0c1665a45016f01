description: Report 003 - as report003-hardcore-random-b100 with batch 256
extends: report003-hardcore-random-b100
algo:
  batch_size: 256
