description: Report 004 experiment 3 on BipedalWalkerHardcore-v3 - the same search from table 1's Hardcore column (target entropy -2, batch 300)
extends: report004-hardcore
algo:
  learning_starts: 5000
run:
  total_steps: 500000
  eval_every: 50000
  eval_episodes: 5
  checkpoint_every: 50000
  log_every: 5000
sweep:
  space:
    algo.lr_actor: {loguniform: [1.0e-4, 1.0e-3]}
    algo.lr_critic: {same_as: algo.lr_actor}
    algo.lr_alpha: {same_as: algo.lr_actor}
    algo.gamma: {choice: [0.98, 0.99, 0.995]}
    algo.tau: {loguniform: [0.001, 0.02]}
    algo.target_entropy: {uniform: [-6.0, -1.0]}
    algo.batch_size: {choice: [256, 300, 512]}
    algo.hidden_sizes: {choice: [[256, 256], [512, 512]]}
  start_with:
    - {algo.lr_actor: 3.0e-4, algo.gamma: 0.99, algo.tau: 0.002, algo.target_entropy: -2.0, algo.batch_size: 300,
       algo.hidden_sizes: [512, 512]}
  seeds: [42]
  n_trials: 30
  sampler: tpe
  startup_trials: 8
  pruner: {name: median, startup_trials: 4}
  objective: {metric: return_mean, last_k: 3, over_seeds: mean, direction: maximize}
