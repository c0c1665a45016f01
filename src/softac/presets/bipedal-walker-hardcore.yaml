description: CrossQ with TQC's critics on BipedalWalkerHardcore-v3 - RL Zoo's TQC settings, batch-renormalised critics without targets (picked by the Hardcore pilots), report 003's refined reward
# Where each setting comes from. "RL Zoo" is rl-baselines3-zoo's hyperparams/tqc.yml, BipedalWalkerHardcore-v3: its
# TQC is the best published Hardcore agent we compare with (235 +- 111 over 100 episodes at 2M steps; its SAC: 4.4).
env:
  id: BipedalWalkerHardcore-v3
  bipedal:
    # Report 003's refined reward (a fall -10, the rest x10) for training; evaluations report the env's own score.
    # On BipedalWalker-v3 it reached 201 at 50k steps where the raw reward was still at -100 (bipedal-walker's
    # side-by-side run); Tianshou's ~280 and TD3-FORK's >= 300 on Hardcore both soften the fall penalty too.
    refined_reward: true
    terrain: random                  # report 003's test: a new terrain every episode, evaluations on unseen ones
algo:
  name: sac
  critic: quantile                   # TQC (Kuznetsov et al. 2020), as RL Zoo's best Hardcore agent
  n_quantiles: 25                    # RL Zoo / sb3-contrib default
  top_quantiles_to_drop: 2           # per critic, 4 of the 50 pooled atoms: RL Zoo / sb3-contrib default
  n_critics: 2                       # RL Zoo / sb3-contrib default
  # CrossQ (Bhatt, Palenicek et al. 2024): batch-renormalised critics, no target critics, the actor every 3rd
  # critic step, Adam's beta1 0.5 (the paper's and sb3-contrib's pairing). Picked by the pilots (BENCHMARKS,
  # Hardcore; seed 0, 20 unseen terrains): at 300k env steps 229.7 / 65 % success against 182.7 / 50 % for the
  # RL Zoo's TQC alone and 85.0 at 200k for a replay ratio of 2 with resets (behind after each reset, and twice the
  # updates); at 400k 278.8 / 85 % (its 425k checkpoint over 100 terrains: 195.2 +- 130.8, 53 %). Its update
  # costs ~1.1x TQC's here. The other candidates stay settings: algo.crossq=false algo.policy_delay=1
  # algo.adam_beta1=0.9 is the RL Zoo's TQC, adding algo.gradient_steps=2 algo.reset_every=200000 the replay ratio
  # of 2 with resets.
  crossq: true
  policy_delay: 3
  adam_beta1: 0.5
  hidden_sizes: [400, 300]           # RL Zoo: net_arch [400, 300] (larger than bipedal-walker's 256x256)
  batch_size: 256                    # RL Zoo
  lr_actor: 7.3e-4                   # RL Zoo: lin_7.3e-4 for every optimiser, decayed linearly to 0 ...
  lr_critic: 7.3e-4
  lr_alpha: 7.3e-4
  lr_schedule: linear                # ... over the run (lr_floor 0)
  gamma: 0.99                        # RL Zoo
  tau: 0.01                          # RL Zoo
  learn_alpha: true                  # RL Zoo: ent_coef auto, target entropy -dim(A) = -4
  learning_starts: 10000             # RL Zoo
  update_every: 1                    # RL Zoo: train_freq 1, gradient_steps 1
  gradient_steps: 1
buffer:
  capacity: 1000000                  # RL Zoo
  # The replay goes into each checkpoint, so a 2M-step run stopped on one machine resumes exactly on another: the
  # checkpoint with a full 1M replay is 0.22 GB (6 MB without it: `python bench/hardcore_speed.py --checkpoint-size`).
  save_with_checkpoint: true
run:
  total_steps: 2000000               # RL Zoo's n_timesteps, the issue's budget
  eval_every: 50000
  eval_episodes: 20                  # the 100-episode test is `softac eval RUN` (100 unseen terrains by default)
  checkpoint_every: 100000
  log_every: 5000
