description: Report 001's 3D biped on MuJoCo (softac/Biped3D-v0) - SAC with learned alpha, to walk to a flag 5-10 m away under the nine-term shaped reward; a fall ends the episode
env:
  id: softac/Biped3D-v0
  biped3d:
    episode_steps: 2500        # report 001's fig. 4: 2,500-step episodes at 50 Hz (50 s)
    # A fall ends the episode. Report 001's robot may lie fallen and get up again; trained that way (seed 0,
    # 200k steps) it reached a flag in at most 2 of an evaluation's 5 episodes, its replay filled with steps on
    # the ground, where with falls ending the episode every seed of 3 walked to flags from 150k-175k on
    # (BENCHMARKS.md).
    terminate_on_fall: true
algo:
  name: sac
  learn_alpha: true            # target entropy -dim(A) = -10
  lr_actor: 3.0e-4
  lr_critic: 3.0e-4
  lr_alpha: 3.0e-4
  gamma: 0.99
  tau: 0.005
  batch_size: 256
  hidden_sizes: [256, 256]
  learning_starts: 10000
buffer:
  capacity: 1000000
  save_with_checkpoint: true   # exact resume: the replay goes into the checkpoint
run:
  total_steps: 1000000
  eval_every: 25000
  eval_episodes: 10
  checkpoint_every: 50000
  log_every: 5000
