# Reproduction on the GPU (docs/results.md): paper Fig. 2 left/middle, bernoulli embedding,
# 3 alpha2 values x 3 seeds as one vmapped program:  python -m skill_mjx sweep --exp experiments/gpu-pointmass-4goal-bernoulli.yaml
base: pointmass-4goal-bernoulli.yaml
lr_policy: 3.0e-4  # the rate its GPU results (docs/results.md §1-GPU) were run at
num_envs: 256
batch_size: 256
updates_per_iter: 1
chunk_iters: 100
total_env_steps: 2000000
learning_starts: 10000
eval_every: 200000
eval_samples: 25
eval_episodes: 4
grid:
  alpha2: [0.01, 0.1, 0.3]
  seed: [0, 1, 2]
