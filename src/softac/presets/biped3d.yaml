description: Report 001's 3D biped on MuJoCo (softac/Biped3D-v0) - SAC with learned alpha, to walk to a flag 5-10 m away under the nine-term shaped reward (not yet tuned)
env:
  id: softac/Biped3D-v0
  biped3d:
    episode_steps: 2500        # report 001's fig. 4: 2,500-step episodes at 50 Hz (50 s)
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
