description: Report 000 §3.4 - asymmetric SAC on softac/Racing-v0, the actor drives from 4 gray 64x64 frames, the critics also read the car state
env:
  id: softac/Racing-v0
  racing: {size: 64, frame_stack: 4, action_repeat: 2}
algo:
  name: sac
  actor_keys: [image]
  critic_keys: [image, state]
  share_encoder: true
  actor_encoder_grad: false
  hidden_sizes: [256, 256]
  encoder_features: 64
  batch_size: 128
  lr_actor: 3.0e-4
  lr_critic: 3.0e-4
  lr_alpha: 3.0e-4
  learning_starts: 2000
  # DrQ's random shift of the sampled frames: without it every pixel critic here diverged by 100k-130k steps
  # (docs/notes/benchmarks-log-2026-12.md, report 000); with it the asymmetric agent drove at 30k
  image_shift: 4
  # the CNN reads x - 0.5, as DrQ and SAC-AE do: on frames in [0, 1] it lost 31 of its 32 first-layer filters by 30k
  # steps; centred, none (docs/notes/benchmarks-log-2026-12.md, report 000)
  frames_centred: true
  update_every: 2
  precision: auto  # bf16 convolutions and MLP matmuls where the CPU has them (fp32 masters): ~1.6x a pixel update
buffer:
  capacity: 200000
run:
  total_steps: 250000
  eval_every: 10000
  eval_episodes: 3
  checkpoint_every: 10000
  log_every: 2000
  threads: 1
