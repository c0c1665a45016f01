description: Report 000's asymmetric agent - which setting keeps its critic from diverging past ~100k steps (seed 0, 150k steps)
# The first two seed-0 runs of `racing-asymmetric` drove from pixels by 40k-70k steps and then, at ~85k-105k, lost
# their returns while the critics' Q rose (docs/notes/benchmarks-log-2026-12.md, "Both asymmetric agents collapsed"). The symmetric agent,
# whose actor also reads the car state, held out to ~130k and then began to go the same way. At 130k the asymmetric
# critic's Q on replayed batches reached 239-300 (99.9 % quantile / max; rewards lie in [-0.55, 2.95], a lap's
# discounted return is ~25) and its median |TD error| was 1.1 against a mean reward of 0.18 (491-528 and 1.26 at
# 140k: bench/critic_check.py). Two suspects, one
# learner each: the actor reads only features of a CNN that the critic alone trains, so every critic step moves the
# actor's input (own-encoders, shared-actor-grad); and bf16, whose Q resolution at Q ~ 30 (0.125) is coarser than
# the time penalty (0.05) (fp32; the DINO run, in fp32 without a CNN, collapsed too, so it is the lesser suspect).
compare:
  seeds: [0]
  out_dir: runs/report000-asymmetric-ablation
  overrides: {run.total_steps: 150000, buffer.save_with_checkpoint: true}
  learners:
    # the preset now shifts its frames (drq-shift) and centres them (centred); the other suspects run without either
    shared-detached: {preset: racing-asymmetric, overrides: {algo.image_shift: 0, algo.frames_centred: false}}   # the critic trains the shared CNN
    shared-actor-grad: {preset: racing-asymmetric, overrides: {algo.image_shift: 0, algo.frames_centred: false, algo.actor_encoder_grad: true}}
    own-encoders: {preset: racing-asymmetric, overrides: {algo.image_shift: 0, algo.frames_centred: false, algo.share_encoder: false}}
    fp32: {preset: racing-asymmetric, overrides: {algo.image_shift: 0, algo.frames_centred: false, algo.precision: fp32}}
    # DrQ's remedy for pixel critics that overfit and diverge: random shifts of the sampled frames (+ ~2 ms a batch)
    drq-shift: {preset: racing-asymmetric, overrides: {algo.frames_centred: false}}
    # the input's sign: x in [0, 1] against DrQ's x - 0.5 (the shifted run's first convolution had 31 of 32 filters
    # dead by 30k steps on replayed frames, 1-3 at initialisation; 0 with centred frames: bench/critic_check.py)
    centred: {preset: racing-asymmetric}   # the preset since 2026-12-14 06:20 UTC
