description: Report 000 §3.3 - symmetric SAC on softac/Racing-v0, actor and critics both read the frames and the car state through one CNN
extends: racing-asymmetric
algo:
  actor_keys: [image, state]
  critic_keys: [image, state]
