#!/usr/bin/env bash
# The point-mass reproduction on one GPU, in one device call (docs/results.md, GPU rows).
#   bash experiments/repro/pointmass_gpu.sh OUT_DIR [STAGE ...]
# Every experiment is one vmapped sweep (grid points x seeds in lock-step); results are
# written after each experiment, so a call cut short keeps what finished. On an H100 an
# 18-point grid of 1 M env steps took 89 s, compile and analysis included (results.md 1-GPU).
# Budget per point: STEPS env steps (default 1 M), 128 envs, batch 128 x N=10, 2 updates per
# iteration (replay ratio 20, the CPU profile's). Per-point metrics are packed into
# OUT/metrics-<stage>.tgz (the device tool brings back a limited number of files).
# Stages (default: all, in this order): lremb gauss-long alpha zperiod leftright dup
set -u
OUT=${1:?usage: pointmass_gpu.sh OUT_DIR [STAGE ...]}
shift
STAGES=${*:-lremb gauss-long alpha zperiod leftright dup}
STEPS=${STEPS:-1000000}
mkdir -p "$OUT"
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/skill_mjx_jax_cache}
P="python3 experiments/repro/pointmass.py --out $OUT --runs /tmp/skill_mjx_repro_runs"
S="--set num_envs=128 batch_size=128 updates_per_iter=2 total_env_steps=$STEPS learning_starts=10000 chunk_iters=100 eval_every=0"

pack() {  # per-point metrics folders -> one archive per stage
    (cd "$OUT" && ls -d ./*-metrics >/dev/null 2>&1 && tar czf "metrics-$1.tgz" ./*-metrics && rm -rf ./*-metrics)
}

for stage in $STAGES; do
    case $stage in
    lremb)  # a slow embedding (lr_embedding << lr_policy) holds p(z|t) (results.md 1d, 1-GPU)
        $P --only 4goal-bernoulli $S --grid lr_embedding=3e-6,1e-5,3e-5 alpha2=0.1,0.2 seed=0,1,2 --tag=-lremb
        $P --only 4goal-gaussian $S --grid lr_embedding=1e-5,3e-4 alpha2=0.03,0.1 seed=0,1,2 --tag=-lremb ;;
    gauss-long)  # the setting that reached 2 / 1 / 4 goals at 1 M steps, 5x longer, 6 seeds
        $P --only 4goal-gaussian --set num_envs=128 batch_size=128 updates_per_iter=2 total_env_steps=$((5 * STEPS)) \
            learning_starts=10000 chunk_iters=100 eval_every=0 lr_embedding=1e-5 \
            --grid alpha2=0.1 seed=0,1,2,3,4,5 --tag=-long ;;
    alpha)
        $P --only 4goal-bernoulli $S --grid lr_embedding=1e-5 alpha1=0.01,2.0,5.0 alpha2=0.03,0.1,0.2 seed=0,1,2 --tag=-alpha ;;
    zperiod)  # z resampled every 10 / 25 steps of the 50-step episode in pretraining (results.md 1f); 0 is lremb's
        for zp in 10 25; do
            $P --only 4goal-bernoulli $S lr_embedding=1e-5 z_period=$zp --grid alpha2=0.1 seed=0,1,2 --tag=-z$zp
        done ;;
    leftright)  # slow from the start, fast-then-slow (2k / 8k updates at lr_policy), shared rate (results.md 3)
        $P --only leftright-inference,leftright-noinference $S lr_embedding=1e-5 \
            --grid lr_embedding_switch=0,2000,8000,1e9 seed=0,1,2 ;;
    dup)
        $P --only 4task-dup $S lr_embedding=1e-5 --grid lr_embedding_switch=0,2000,1e9 alpha2=0.01,0.1 seed=0,1,2 ;;
    *)
        echo "unknown stage $stage (lremb gauss-long alpha zperiod leftright dup)" >&2; exit 2 ;;
    esac
    pack "$stage"
done
