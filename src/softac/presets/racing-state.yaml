description: Upper bound for report 000 - SAC on softac/Racing-v0 from the privileged car state alone (no pixels)
extends: racing-asymmetric
algo:
  actor_keys: [state]
  critic_keys: [state]
  image_shift: 0  # no frames to shift
  frames_centred: false  # no frames
  precision: auto  # no image encoder: the hand-written (compiled) update, not the pixel agents' fp32 autograd
