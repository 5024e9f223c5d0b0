# Mixed precision (compute_dtype: bfloat16) against float32 on the CPU 4-goal default, 3 seeds
# (docs/results.md §1e; float32: the lr_policy 1e-4, τ 0.02 points of sweep-pointmass-4goal-lr.yaml):
#   make sweep EXP=experiments/sweep-pointmass-4goal-bf16.yaml
base: pointmass-4goal.yaml
compute_dtype: bfloat16
total_env_steps: 50000
grid:
  seed: [0, 1, 2]
