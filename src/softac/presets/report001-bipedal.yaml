description: Report 001's grid on BipedalWalker-v3 - DDPG, TD3, SAC with fixed alpha (min / mean / median critic aggregation), SAC with learned alpha
compare:
  seeds: [0, 1, 2]
  threshold: 200
  out_dir: runs/report001-bipedal
  overrides:
    run.total_steps: 300000
    run.eval_every: 10000
    run.eval_episodes: 10
    run.checkpoint_every: 25000
    buffer.save_with_checkpoint: true   # exact resume across sessions: the replay goes into the checkpoint
  learners:
    ddpg: {preset: report001-ddpg}
    td3: {preset: report001-td3}
    sac-fixed-min: {preset: report001-sac-fixed, overrides: {algo.aggregation: min}}
    sac-fixed-mean: {preset: report001-sac-fixed, overrides: {algo.aggregation: mean}}
    # The median of 2 critics is their mean, so the median learner has 3: the smallest N where they differ.
    sac-fixed-median: {preset: report001-sac-fixed, overrides: {algo.aggregation: median, algo.n_critics: 3}}
    sac-learned: {preset: report001-sac-learned}
