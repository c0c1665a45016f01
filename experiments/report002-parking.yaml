description: Report 002's comparison on parking-v0 - DDPG (OU noise), PPO, SAC and linear SARSA
compare:
  seeds: [0, 1, 2]
  out_dir: runs/report002-parking
  overrides:
    run.total_steps: 200000
    run.eval_every: 10000
  learners:
    ddpg: {preset: report002-ddpg}
    ppo: {preset: report002-ppo}
    sac: {preset: parking-sac-her, overrides: {buffer.her_strategy: none, env.parking.episode_steps: 200}}
    sarsa: {preset: report002-sarsa}
