description: SAC with constant learning rates on BipedalWalker-v3 - the bipedal-walker preset before TQC and the linear lr (it reaches 300 by 100k steps, then loses it on some seeds)
env:
  id: BipedalWalker-v3
  bipedal:
    # Report 003's refined reward (fall -10, the rest x10) for training; evaluation reports the true score.
    # Side by side at seed 0 (docs/notes/benchmarks-log-2026-12.md) it reached 201 at 50k steps where the raw reward was still at -100.
    refined_reward: true
algo:
  name: sac
  lr_actor: 7.3e-4
  lr_critic: 7.3e-4
  lr_alpha: 7.3e-4
  gamma: 0.98
  tau: 0.02
  batch_size: 256
  hidden_sizes: [256, 256]
  learning_starts: 10000
buffer:
  capacity: 300000
  save_with_checkpoint: true
run:
  total_steps: 500000
  eval_every: 25000
  eval_episodes: 10
  checkpoint_every: 50000
  log_every: 5000
