env:
  id: BipedalWalkerHardcore-v3
  imports: []
  wrappers: []
  max_episode_steps: null
  n_envs: 1
  step_beside_update: false
  kwargs: {}
  bipedal:
    refined_reward: true
    terrain: random
    terrain_seed: 0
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
  racing:
    size: 64
    frame_stack: 4
    view: 50.0
    action_repeat: 1
    tile_reward: 1.0
    time_penalty: 0.05
    offroad_penalty: 0.5
    offroad_limit: 50
    no_progress_limit: 100
    max_frames: 1000
    map_resolution: 2.0
    lap_complete_percent: 0.95
    rules: softac
    render_size: 256
    features: null
    vit_path: null
    vit_arch: dino-vits16
    vit_block: -1
    vit_pool: 2
    vit_size: null
    vit_dtype: auto
  biped3d:
    frame_skip: 5
    episode_steps: 2500
    terminate_on_fall: false
    fall_height: 0.55
    flag_distance:
    - 5.0
    - 10.0
    flag_bearing: 90.0
    reach_radius: 0.5
    after_reach: move
    target_speed: 1.0
    reset_noise: 0.02
    progress_weight: 10.0
    speed_weight: 0.1
    fall_weight: -20.0
    fallen_weight: -0.1
    get_up_try_weight: 5.0
    get_up_weight: 5.0
    feet_contact_weight: 0.05
    approach_weight: 10.0
    reach_weight: 100.0
  pomdp:
    mask: none
    flicker_p: 0.0
    noise_std: 0.0
algo:
  name: sac
  gamma: 0.99
  batch_size: 256
  hidden_sizes:
  - 400
  - 300
  activation: relu
  actor_keys: null
  critic_keys: null
  cnn_channels:
  - 32
  - 64
  - 64
  encoder_features: 256
  frames_centred: false
  precision: auto
  compile: auto
  lr_schedule: linear
  lr_floor: 0.0
  tau: 0.01
  lr_actor: 0.00073
  lr_critic: 0.00073
  n_critics: 2
  aggregation: min
  learning_starts: 10000
  update_every: 1
  gradient_steps: 1
  exploration_schedule: constant
  exploration_end: null
  lr_alpha: 0.00073
  alpha: 0.2
  learn_alpha: true
  target_entropy: null
  reward_scale: 1.0
  actor_update: after_critic
  log_std_min: -20.0
  log_std_max: 2.0
  share_encoder: true
  actor_encoder_grad: false
  state_prediction: 0.0
  observation_critic: 0.0
  image_shift: 0
  critic: quantile
  n_quantiles: 25
  top_quantiles_to_drop: 2
  critic_layer_norm: false
  reset_every: 0
  reset:
  - actor
  - critic
  crossq: true
  batch_renorm_momentum: 0.01
  batch_renorm_warmup: 100000
  policy_delay: 3
  adam_beta1: 0.5
  memory: none
  memory_hidden: 128
  memory_inputs:
  - obs
  - action
  memory_shared: false
  sequence_length: 64
  burn_in: 0
  memory_start: zero
buffer:
  capacity: 1000000
  save_with_checkpoint: true
  her_strategy: none
  her_k: 4
run:
  total_steps: 2000000
  seed: 0
  eval_every: 25000
  eval_episodes: 20
  checkpoint_every: 25000
  log_every: 5000
  out_dir: runs
  name: null
  device: cpu
  threads: 1
  flush_denormal: true
  progress: false
  video_every: 0
  resumed_from_snapshot: []
description: TQC (SAC with truncated quantile critics) on BipedalWalkerHardcore-v3
  - RL Zoo's TQC settings with report 003's refined reward; a candidate, not yet tuned
  to the issue 24 goal
compare: {}
