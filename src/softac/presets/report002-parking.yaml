description: Report 002's comparison on parking-v0 (200-step episodes, no walls) - SAC+HER, DDPG+HER (OU noise), PPO, linear SARSA
compare:
  seeds: [0, 1, 2]
  out_dir: runs/report002-parking
  overrides:
    run.total_steps: 200000
    run.eval_every: 10000
  learners:
    sac-her: {preset: parking-sac-her, overrides: {env.parking.episode_steps: 200}}
    ddpg-her: {preset: parking-ddpg-her}
    ppo: {preset: report002-ppo}
    sarsa: {preset: report002-sarsa}
