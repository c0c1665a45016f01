description: Report 001's 3D experiment (§3.2, fig. 4b) on softac/Biped3D-v0 - SAC with learned alpha against SAC with fixed alpha 0.01 and TD3
compare:
  seeds: [0, 1, 2]
  out_dir: runs/report001-3d
  overrides:
    run.total_steps: 1000000
    run.eval_every: 25000
    run.eval_episodes: 10
    run.checkpoint_every: 50000
    buffer.save_with_checkpoint: true   # exact resume across sessions: the replay goes into the checkpoint
  learners:
    sac-learned: {preset: biped3d}
    sac-fixed: {preset: biped3d, overrides: {algo.learn_alpha: false, algo.alpha: 0.01}}
    td3: {preset: biped3d-td3}
