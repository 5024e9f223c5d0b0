#!/usr/bin/env bash
# The arm pipeline end to end at toy size (CPU, a few minutes per step): pretrain the family's
# skills for `ours`, `taskid` and `noinference`, transfer each with its method and run `scratch`,
# then `make plot` over the transfer runs. It checks the path, not learning (that is docs/results.md).
#
#   bash experiments/repro/arm_smoke.sh railpush [/tmp/arm-smoke]
set -euo pipefail
FAMILY=${1:?family: springwall | lwall | railpush}
ROOT=${2:-/tmp/arm-smoke}/$FAMILY
PY=${PY:-.venv/bin/python}
TINY="num_envs=2 batch_size=4 replay_capacity=2000 episode_length=50 z_period=10 chunk_iters=10 eval_episodes=1 eval_samples=1"
mkdir -p "$ROOT"
for METHOD in ours taskid noinference; do
  case $METHOD in ours) CFG=experiments/$FAMILY.yaml ;; *) CFG=experiments/$FAMILY-$METHOD.yaml ;; esac
  $PY -m skill_mjx pretrain --task "$FAMILY" --config "$CFG" $TINY total_env_steps=200 learning_starts=60 \
      eval_every=200 checkpoint_every=200 run_dir="$ROOT" run_name="pre-$METHOD"
  $PY -m skill_mjx transfer --task "$FAMILY" --method "$METHOD" --ckpt "$ROOT/pre-$METHOD" $TINY \
      total_env_steps=200 learning_starts=40 eval_every=200 run_dir="$ROOT" run_name="transfer-$METHOD"
done
$PY -m skill_mjx transfer --task "$FAMILY" --method scratch $TINY total_env_steps=200 learning_starts=40 \
    eval_every=200 run_dir="$ROOT" run_name="transfer-scratch"
RUNS=(); for d in "$ROOT"/transfer-*; do RUNS+=(--run "$d"); done
$PY -m skill_mjx.plots "${RUNS[@]}" --out "$ROOT/plots"
ls "$ROOT/plots"
