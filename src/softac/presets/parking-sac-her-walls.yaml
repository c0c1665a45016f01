description: SAC+HER on highway-env parking-v0 with walls (highway-env's default); peers report ~0% success, our goal is 50%
extends: parking-sac-her
env:
  parking:
    walls: true
run:
  total_steps: 200000
