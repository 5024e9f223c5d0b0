# The Bernoulli 4-goal default against the policy rate, 3 seeds (docs/results.md §1c):
#   make sweep EXP=experiments/sweep-pointmass-4goal-bernoulli-lr.yaml
base: pointmass-4goal-bernoulli.yaml
total_env_steps: 50000
grid:
  lr_policy: [3.0e-4, 1.0e-4]
  seed: [0, 1, 2]
