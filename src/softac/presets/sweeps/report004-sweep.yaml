description: Report 004 experiment 3 - SAC v2's tuning on BipedalWalker-v3 (learning rate, discount, Polyak coefficient, target entropy, batch and hidden size), starting from its table 1
# Every trial trains report004-walker (table 1's walker column) with the sampled settings; the first trial is
# table 1 itself, so the table shows where the search went from the published setting.
extends: report004-walker
algo:
  learning_starts: 5000
run:
  total_steps: 200000
  eval_every: 20000
  eval_episodes: 5
  checkpoint_every: 20000
  log_every: 5000
sweep:
  space:
    algo.lr_actor: {loguniform: [1.0e-4, 1.0e-3]}   # report 004: one learning rate l_r for all three Adams
    algo.lr_critic: {same_as: algo.lr_actor}
    algo.lr_alpha: {same_as: algo.lr_actor}
    algo.gamma: {choice: [0.98, 0.99, 0.995]}
    algo.tau: {loguniform: [0.001, 0.02]}           # report 004's Polyak coefficient
    algo.target_entropy: {uniform: [-6.0, -1.0]}    # H-bar; -dim(A) = -4
    algo.batch_size: {choice: [256, 300, 512]}
    algo.hidden_sizes: {choice: [[256, 256], [512, 512]]}
  start_with:
    - {algo.lr_actor: 3.0e-4, algo.gamma: 0.99, algo.tau: 0.002, algo.target_entropy: -4.0, algo.batch_size: 512,
       algo.hidden_sizes: [512, 512]}
  seeds: [42]                 # report 004 seeded every run with 42
  n_trials: 30
  sampler: tpe
  startup_trials: 8
  pruner: {name: median, startup_trials: 4}   # no pruning in the first third of a run (the RL Zoo's warm-up)
  objective: {metric: return_mean, last_k: 3, over_seeds: mean, direction: maximize}
