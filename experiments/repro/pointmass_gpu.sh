#!/usr/bin/env bash
# The point-mass reproduction on one GPU, in one device call (docs/results.md, GPU rows).
#   bash experiments/repro/pointmass_gpu.sh OUT_DIR
# Every experiment is one vmapped sweep (grid points x seeds in lock-step); results are
# written after each experiment, so a call cut short keeps what finished.
# Budget per point: 1 M env steps, 128 envs, batch 128 x N=10, 2 updates per iteration
# (replay ratio 20, the CPU profile's; 15.6 k updates).
set -u
OUT=${1:?usage: pointmass_gpu.sh OUT_DIR}
mkdir -p "$OUT"
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/skill_mjx_jax_cache}
P="python3 experiments/repro/pointmass.py --out $OUT --runs /tmp/skill_mjx_repro_runs"
S="--set num_envs=128 batch_size=128 updates_per_iter=2 total_env_steps=1000000 learning_starts=10000 chunk_iters=100 eval_every=0"
# A slow embedding (lr_embedding << lr_policy) kept p(z|t) spread and reached 2 goals on CPU
# (docs/results.md 1d): first, its grid; then the alpha grid and the other figures.
$P --only 4goal-bernoulli $S --grid lr_embedding=3e-6,1e-5,3e-5 alpha2=0.1,0.2 seed=0,1,2 --tag=-lremb
$P --only 4goal-gaussian $S --grid lr_embedding=1e-5,3e-4 alpha2=0.03,0.1 seed=0,1,2 --tag=-lremb
$P --only 4goal-bernoulli $S --grid alpha1=0.01,2.0,5.0 alpha2=0.03,0.1,0.2 seed=0,1,2
$P --only leftright-inference,leftright-noinference $S --grid seed=0,1,2
$P --only 4task-dup $S --grid alpha2=0.01,0.1 seed=0,1,2
