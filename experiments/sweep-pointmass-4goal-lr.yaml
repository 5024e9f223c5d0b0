# Why the CPU 4-goal defaults use lr_policy 1e-4 (docs/results.md §1c): the default run's
# end-of-run success against the policy rate and τ, 3 seeds, as ONE vmapped program:
#   make sweep EXP=experiments/sweep-pointmass-4goal-lr.yaml
base: pointmass-4goal.yaml
total_env_steps: 50000
grid:
  lr_policy: [3.0e-4, 1.0e-4]
  tau: [0.02, 0.005]
  seed: [0, 1, 2]
