description: Report 000's own setting - asymmetric SAC in TrackMania 2020 through tmrl (needs the game, tmrl and tmrl's TM20FULL config; real time, 20 steps/s)
extends: racing-asymmetric
env:
  id: softac/Trackmania-v0
  racing: null  # none of softac/Racing-v0's options: tmrl's own config.json sets up the game's frames
run:
  eval_every: 20000
  eval_episodes: 1
