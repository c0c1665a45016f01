description: Report 000 §3.5 - asymmetric SAC on frozen DINO ViT-S/16 features of the frames (random-init backbone unless env.racing.vit_path names the weights)
extends: racing-asymmetric
env:
  racing: {features: vit, vit_path: null, vit_arch: dino-vits16, vit_block: -1, vit_pool: 2, vit_size: 64}
algo:
  actor_keys: [features]
  critic_keys: [features, state]
  image_shift: 0  # the frozen features are taken once per frame when collected: no frames to shift at sample time
  frames_centred: false  # no CNN: the frozen ViT reads the frames
  precision: fp32  # the token head's update gains nothing from bf16 (17.0 against 18.0 ms, bench/pixel_update.py)
