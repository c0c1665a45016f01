description: Report 003 - learned-alpha SAC on one fixed Hardcore terrain (seed 0), refined reward, batch 256
extends: report003-hardcore-random-b256
env:
  bipedal: {terrain: fixed, terrain_seed: 0}
