description: Report 003 - learned-alpha SAC on one fixed Hardcore terrain (seed 2), refined reward, batch 256
extends: report003-hardcore-fixed-seed0
env:
  bipedal: {terrain_seed: 2}
