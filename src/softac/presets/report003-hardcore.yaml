description: Report 003 on BipedalWalkerHardcore-v3 - learned-alpha SAC, refined reward; random terrain at batch 100 and 256, fixed terrain seed 0 and seed 2; each tested over 100 episodes
compare:
  seeds: [0]
  out_dir: runs/report003-hardcore
  overrides:
    # Report 003 trains 2,000 episodes (~5 h on its CPU); 2M steps is the issue's budget for Hardcore.
    run.total_steps: 2000000
    # Report 003 tests each model over 100 episodes; the table's final eval is that test, on the run's training
    # terrain: unseen random terrains for the random runs (evaluation seeds never meet training seeds), the fixed
    # terrain itself for the fixed runs (a deterministic policy then repeats one episode).
    run.eval_every: 100000
    run.eval_episodes: 100
    run.checkpoint_every: 100000
    # A 2M-step run spans sittings and machines: the replay goes into the checkpoint for an exact resume
    # (~0.2 GB at 1M transitions, the presets' buffer).
    buffer.save_with_checkpoint: true
  learners:
    random-b100: {preset: report003-hardcore-random-b100}
    random-b256: {preset: report003-hardcore-random-b256}
    fixed-seed0: {preset: report003-hardcore-fixed-seed0}
    fixed-seed2: {preset: report003-hardcore-fixed-seed2}
