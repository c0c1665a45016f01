description: Report 002's DDPG (512-256, OU exploration noise, 200-step episodes, no walls) with hindsight replay
extends: report002-ddpg
buffer:
  capacity: 1000000
  her_strategy: future
  her_k: 4
