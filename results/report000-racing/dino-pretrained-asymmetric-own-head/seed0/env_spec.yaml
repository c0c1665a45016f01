id: softac/Racing-v0
observation:
  features:
    shape:
    - 4
    - 5
    - 384
    dtype: float16
  image:
    shape:
    - 4
    - 64
    - 64
    dtype: uint8
  state:
    shape:
    - 7
    dtype: float32
action_low:
- -1.0
- 0.0
- 0.0
action_high:
- 1.0
- 1.0
- 1.0
frame_stacks:
- image
- features
metrics:
- info_key: is_success
  name: success_rate
  label: success
  percent: true
- info_key: carracing_score
  name: carracing_score
  label: CarRacing-v3 score (the task's endings)
  percent: false
reward_terms: []
