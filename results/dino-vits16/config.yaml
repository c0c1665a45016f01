description: ''
out_dir: runs/dino-vits16
env:
  id: softac/Racing-v0
  imports: []
  wrappers: []
  max_episode_steps: null
  n_envs: 1
  step_beside_update: false
  kwargs: {}
  bipedal:
    refined_reward: false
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
    action_repeat: 2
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
data:
  source: scripted
  frames: 10000
  episode_steps: 250
  seed: 0
  replay: null
  cache: null
arch: dino-vits16
patch_size: null
image_size: null
local_size: null
global_crops_scale:
- 0.5
- 1.0
local_crops_scale:
- 0.15
- 0.5
local_crops_number: 2
flip: false
jitter_probability: 0.8
brightness: 0.2
contrast: 0.2
blur_sigma:
- 0.1
- 2.0
blur_probability:
- 1.0
- 0.1
- 0.5
solarization_probability: 0.0
out_dim: 256
hidden_dim: 512
bottleneck_dim: 256
head_layers: 3
use_bn_in_head: true
norm_last_layer: true
warmup_teacher_temp: 0.02
teacher_temp: 0.02
warmup_teacher_temp_epochs: 0
student_temp: 0.1
center_momentum: 0.9
momentum_teacher: 0.996
epochs: 20
batch_size: 64
lr: 0.002
min_lr: 1.0e-06
warmup_epochs: 2
weight_decay: 0.04
weight_decay_end: 0.4
clip_grad: 3.0
freeze_last_layer: 1
precision: auto
device: cpu
threads: 2
seed: 0
checkpoint_every: 200
log_every: 10
progress: false
