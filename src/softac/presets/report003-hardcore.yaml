description: Report 003 on BipedalWalkerHardcore-v3 - learned-alpha SAC, refined reward; random terrain at batch 100 and 256, fixed terrain seed 0 and seed 2; each tested over 100 episodes
compare:
  seeds: [0]
  out_dir: runs/report003-hardcore
  overrides:
    # Report 003 trains 2,000 episodes (~5 h on its CPU); 2M steps is the issue's budget for Hardcore.
    run.total_steps: 2000000
    # The evaluations during training follow the curve and pick best.pt; report 003's 100-episode test is the
    # tests below, run once on each run's final policy.
    run.eval_every: 100000
    run.eval_episodes: 10
    run.checkpoint_every: 100000
    # A 2M-step run spans sittings and machines: the replay goes into the checkpoint for an exact resume
    # (~0.2 GB at 1M transitions, the presets' buffer).
    buffer.save_with_checkpoint: true
  learners:
    random-b100: {preset: report003-hardcore-random-b100}
    random-b256: {preset: report003-hardcore-random-b256}
    fixed-seed0: {preset: report003-hardcore-fixed-seed0}
    fixed-seed2: {preset: report003-hardcore-fixed-seed2}
  # Report 003 tests each model over 100 episodes on random terrain and on its training terrain, and gives the
  # success rate and the mean return of the successful episodes. Test episodes are seeded from 10,000,000, so the
  # random terrains are ones no run trained or was selected on. On its fixed terrain a deterministic policy
  # replays one episode: the fixed runs' training-terrain test is one episode 100 times (report 003's was too);
  # a test {stochastic: true, episodes: 100} would sample the policy there instead.
  tests:
    random-terrain: {env.bipedal.terrain: random, episodes: 100}
    training-terrain: {episodes: 100}
