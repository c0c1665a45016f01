env:
  id: softac/Racing-v0
  max_episode_steps: null
  n_envs: 1
  step_beside_update: false
  refined_reward: false
  terrain: random
  terrain_seed: 0
  kwargs:
    size: 64
    frame_stack: 4
    action_repeat: 2
  parking:
    walls: true
    parked_vehicles: 0
    episode_steps: 100
    reward_weights:
    - 1.0
    - 0.3
    - 0.0
    - 0.0
    - 0.02
    - 0.02
    reward_p: 0.5
    success_goal_reward: 0.12
    collision_reward: -5.0
    fast_simulation: true
algo:
  name: sac
  gamma: 0.99
  tau: 0.005
  lr_actor: 0.0003
  lr_critic: 0.0003
  lr_alpha: 0.0003
  batch_size: 128
  hidden_sizes:
  - 256
  - 256
  activation: relu
  n_critics: 2
  aggregation: min
  alpha: 0.2
  learn_alpha: true
  target_entropy: null
  reward_scale: 1.0
  actor_update: after_critic
  log_std_min: -20.0
  log_std_max: 2.0
  learning_starts: 2000
  update_every: 2
  gradient_steps: 1
  actor_keys:
  - image
  critic_keys:
  - image
  - state
  share_encoder: true
  actor_encoder_grad: false
  cnn_channels:
  - 32
  - 64
  - 64
  encoder_features: 64
  frames_centred: true
  image_shift: 4
  precision: auto
  compile: auto
buffer:
  capacity: 200000
  save_with_checkpoint: true
  her_strategy: none
  her_k: 4
run:
  total_steps: 250000
  seed: 0
  eval_every: 10000
  eval_episodes: 3
  checkpoint_every: 10000
  log_every: 2000
  out_dir: runs
  name: null
  device: cpu
  threads: 2
  flush_denormal: true
  progress: false
  video_every: 0
description: "Report 000 \xA73.4 - asymmetric SAC on softac/Racing-v0, the actor drives\
  \ from 4 gray 64x64 frames, the critics also read the car state"
compare: {}
