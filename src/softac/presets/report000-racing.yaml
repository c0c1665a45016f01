description: Report 000 fig. 10 - symmetric, asymmetric, DINO-asymmetric (random-init and DINO-pretrained ViT) and state-only SAC on softac/Racing-v0, 3 seeds, and the asymmetric agent with state prediction, an actor CNN of its own or an auxiliary image-only critic
extends: racing-asymmetric
compare:
  seeds: [0, 1, 2]
  # results/, not runs/: each finished run's logs (config, eval/train/episode CSVs, final_eval.txt, its
  # CarRacing-v3 score) are tracked by git, its checkpoint and TensorBoard files are not (results/.gitignore).
  # A pixel run takes ~1.8 h of one core, so the 3 seeds x 4 agents span several sittings: a later checkout holds
  # the finished runs, `softac compare` skips them, and the tables and figure 10 still cover them.
  out_dir: results/report000-racing
  # the replay goes into each checkpoint (~0.6-1.7 GB), so a run resumes exactly wherever its checkpoint is, or runs on
  # (a longer run.total_steps). 150k steps = 300k frames (action repeat 2), inside the goal's 500k: with DrQ's
  # shift the pixel agents drove by 30k, and their runs without it had collapsed by 100k-130k.
  overrides: {run.total_steps: 150000, buffer.save_with_checkpoint: true}
  learners:
    symmetric: {preset: racing-symmetric}
    asymmetric: {preset: racing-asymmetric}
    # random-init ViT-S/16 unless the weights are given: overrides: {env.racing.vit_path: /models/dino-vits16}
    dino-asymmetric: {preset: racing-dino-asymmetric}
    # the same agent on a ViT-S/16 DINO-pretrained offline on the task's own frames (no published weights are needed);
    # make the weights first: softac pretrain dino seed=0 out_dir=runs/dino-vits16 threads=2 (~1 h of 2 cores in bf16)
    dino-pretrained-asymmetric: {preset: racing-dino-asymmetric, overrides: {env.racing.vit_path: runs/dino-vits16/vit}}
    # the same, reading every patch token of the 4x4 grid instead of their 2x2 average pool: a ridge probe from
    # these tokens to the car state finds more of it (softac probe --vit-pool 4; BENCHMARKS, DINO pretraining)
    dino-pretrained-asymmetric-pool4:
      preset: racing-dino-asymmetric
      overrides: {env.racing.vit_path: runs/dino-vits16/vit, env.racing.vit_pool: 4}
    # the DINO agent whose actor has a token head of its own, trained by the actor's loss, as asymmetric-own-encoder's
    # actor has a CNN of its own: the critics' head need not carry what their state leaf tells them, and with a
    # shared head that is all the image-only actor reads
    dino-pretrained-asymmetric-own-head:
      preset: racing-dino-asymmetric
      overrides: {env.racing.vit_path: runs/dino-vits16/vit, algo.share_encoder: false}
    # the asymmetric agent whose shared CNN also predicts the car state from the frames (a linear decoder trained with
    # the critics): the critics' loss alone need not make the CNN encode what they read as state, and the
    # image-only actor reads nothing else
    asymmetric-state-prediction: {preset: racing-asymmetric, overrides: {algo.state_prediction: 1.0}}
    # the actor with a CNN of its own, trained by the actor's loss, as in report 000's tmrl agents and Pinto et al.'s
    # asymmetric actor-critic: the critics' CNN has no reason to encode what their state leaf already tells them,
    # and in the shared layout that CNN is all the image-only actor reads
    asymmetric-own-encoder: {preset: racing-asymmetric, overrides: {algo.share_encoder: false}}
    # the shared CNN also trained by critics of the frames alone (the symmetric agent's critics, as an auxiliary
    # loss): the privileged critics' loss lets that CNN leave out what their state leaf tells them, while these
    # critics' loss makes it carry what the symmetric agent's CNN does; the actor still maximises the privileged Q
    asymmetric-observation-critic: {preset: racing-asymmetric, overrides: {algo.observation_critic: 1.0}}
    # the upper bound: no pixels at all, the privileged state only
    state-only: {preset: racing-state, overrides: {run.total_steps: 250000}}
