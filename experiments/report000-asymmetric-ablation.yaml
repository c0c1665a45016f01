description: Report 000's asymmetric agent - which encoder setting keeps its critic from diverging past ~100k steps (seed 0, 150k steps)
# The first two seed-0 runs of `racing-asymmetric` drove from pixels by 40k-70k steps and then, at ~85k-105k, lost
# their returns while the critics' Q rose (BENCHMARKS.md, "Both asymmetric agents collapsed"). The symmetric agent,
# whose actor also reads the car state, did not. Its actor reads only features of a CNN that the critic alone
# trains, so every critic step moves the actor's input. These learners change that one thing.
compare:
  seeds: [0]
  out_dir: runs/report000-asymmetric-ablation
  overrides: {run.total_steps: 150000, buffer.save_with_checkpoint: true}
  learners:
    shared-detached: {preset: racing-asymmetric}   # the default: the critic trains the shared CNN
    shared-actor-grad: {preset: racing-asymmetric, overrides: {algo.actor_encoder_grad: true}}   # both losses train it
    own-encoders: {preset: racing-asymmetric, overrides: {algo.share_encoder: false}}   # the actor trains its own CNN
