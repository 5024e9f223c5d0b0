#!/usr/bin/env bash
# Paper Fig. 4 for one arm family on one GPU at a reduced, stated budget, split into device calls
# of under 10 minutes that share DIR (keep it on the machine between the calls; fig4.py resumes):
#
#   bash experiments/repro/fig4_gpu.sh springwall runs/f4-springwall pretrain-ours
#   bash experiments/repro/fig4_gpu.sh springwall runs/f4-springwall pretrain-taskid,transfer ours
#   bash experiments/repro/fig4_gpu.sh springwall runs/f4-springwall transfer noinference,taskid,scratch
#
# (fig4.py's --stages and --methods; finished stages are kept, so a call cut off can be repeated.)
# The tarball holds the pretrained skills (DIR/skills, networks without replay): unpacked into DIR
# with fig4-results.json beside it, a later call, on another machine, runs the transfers.
#
# Pretraining (ours + noinference as one program of 6 points, 12 with two ALPHA3 values; then taskid): 128 envs a point, batch
# 256 x N=10, 8 updates per env step of all envs (replay ratio 160), capped at PRE_S seconds of
# wall clock (compile included); taskid then trains for the env steps ours reached. Transfer: every
# method TR_STEPS env steps (task steps; the default 1,024,000 is whole chunks for the skill methods
# and scratch alike, since a run rounds its budget up to whole chunks) at 256 envs, 16 updates per learner step (a controller
# decision of z_period task steps, or one task step for scratch), TR_S seconds as a safety cap. Everything else is the family's experiment files.
# scratch makes 16 updates a task step, z_period (50) times the skill methods' per env step, so TR_S=150 stops it early
# (railpush, H200, session 45: 460,800 env steps in 177 s; noinference's 1,024,000 took 64 s): give scratch's call TR_S=400
# (fig4.py keeps the transfers that reached their budget under the old TR_S and runs again those it cut).
# ALPHA3 (e.g. 0.01,0.0001): fig4.py's --alpha3, an α3 axis of the ours/noinference program (the
# first value is the one taskid and the transfers use). PRE_EXTRA / TR_EXTRA: more key=value settings
# after the pretraining / transfer ones above (later wins), e.g. PRE_EXTRA="place_scale=0.3" or
# PRE_EXTRA="lr_alpha3=0.001 target_entropy=0.4" (docs/results.md §4l names the candidates).
# SEEDS (default 0,1,2): fig4.py's --seeds, e.g. SEEDS=0,1,2,3,4,5 for 12 points at one α3.
# EXTEND=1: fig4.py's --extend: a pretrain-ours that PRE_S stopped goes on from its checkpoints for
# another PRE_S (the same DIR on the same warm machine, the same settings but STOP_S and PRE_S, which
# may differ call to call), e.g. three calls of
#   EXTEND=1 STOP_S=545 PRE_S=470 bash experiments/repro/fig4_gpu.sh springwall /tmp/f4 pretrain-ours
# (the first call starts it: --extend has nothing to extend yet). Once taskid has pretrained, name pretrain-taskid
# too and it goes on after ours, from its checkpoints, to the env steps ours reached (its transfer waits until then;
# the transfers made at the earlier budget run again), e.g. going on with a carried run:
#   CARRY_IN=runs/carry/carry-railpush.json EXTEND=1 CARRY=1 STOP_S=530 PRE_S=250 ... railpush /tmp/r4 pretrain-ours,pretrain-taskid
# At the end DIR's fig4-results.json and a tarball of its small logs are copied to $OUT when it is set.
# QBIAS=4,7,8 (with $OUT set): then experiments/repro/qbias.py on those pretraining points' exports (the
# critic's Q against Monte-Carlo returns, docs/results.md §4n), its table into $OUT/qbias-FAMILY.json;
# one program for all points and tasks, so on the GPU its first compile is most of it; QBIAS_S caps it
# (default 120 s), so keep STOP_S that much under the call's limit.
# PUSH=5,4,6,8 (with $OUT set): likewise experiments/repro/pushstats.py on those points (block-goal distances and
# steps with two fingers on the block, docs/results.md §4q; its defaults, 8 z samples x 4 episodes a task), into
# $OUT/pushstats-FAMILY.json; PUSH_S caps it
# (default 120 s; it compiles a rollout per point). Each JSON is rewritten after every point, so a cap keeps the
# points done.
# CARRY=1 (with $OUT set): at the end (leave a minute between STOP_S and the call's limit: the stage that STOP_S cuts
# has to end first; session 44's call with 40 s lost its carry), experiments/repro/carry.py packs DIR without its replay (lean checkpoints,
# skills exports, logs; 26.5 MiB in 2 parts for 12 springwall points, session 39) into $OUT/carry-FAMILY.json and its parts, so a later
# session goes on with it; CARRY_IN=path/to/carry-FAMILY.json: first unpack it into DIR (which must not exist yet), e.g.
#   CARRY_IN=runs/carry/carry-springwall.json EXTEND=1 CARRY=1 ... bash experiments/repro/fig4_gpu.sh springwall /tmp/f4 pretrain-ours
# (the device call carrying runs/carry, git-ignored, where the parts of the last call were put). The resumed
# sweep starts from an empty replay, which refills before learning goes on (carry.py's doc).
set -euo pipefail
FAMILY=${1:?family: springwall | lwall | railpush}
DIR=${2:?output folder (kept between calls)}
STAGE=${3:?stages: pretrain-ours, pretrain-taskid, transfer (comma-separated)}
METHODS=${4:-ours,noinference,taskid,scratch}
PY=${PY:-python3}
PRE_S=${PRE_S:-190}
TR_STEPS=${TR_STEPS:-1024000}  # whole chunks for every method: 4 x (20 x 256 x 50) = 200 x (20 x 256)
TR_S=${TR_S:-150}
ALPHA3=${ALPHA3:-}  # empty: the family file's α3 (0.01 since session 20); 0.01,0.0001 puts Table 1's 1e-4 beside it
STOP_S=${STOP_S:-0}  # > 0: stop fig4.py (SIGINT) after this many seconds; finished stages are kept and copied, and a
# pretrain-ours sweep it stops saves every point at that chunk (EXTEND=1 goes on from there; taskid/transfer start over);
# one that lands between a sweep's chunks and its record (its final evaluation, an export) waits for the record
PRE="num_envs=128 batch_size=256 seq_len=10 updates_per_iter=8 chunk_iters=50 eval_every=250000 total_env_steps=20000000 time_limit_s=$PRE_S ${PRE_EXTRA:-}"
TR="num_envs=256 batch_size=256 updates_per_iter=16 chunk_iters=20 eval_every=250000 total_env_steps=$TR_STEPS time_limit_s=$TR_S ${TR_EXTRA:-}"
if [ -n "${CARRY_IN:-}" ]; then
  $PY experiments/repro/carry.py unpack "$CARRY_IN" "$DIR"
fi
PYTHONUNBUFFERED=1 timeout -s INT "$STOP_S" $PY experiments/repro/fig4.py --family "$FAMILY" --out "$DIR" \
  --stages "$STAGE" --methods "$METHODS" --seeds "${SEEDS:-0,1,2}" ${EXTEND:+--extend} ${ALPHA3:+--alpha3 "$ALPHA3"} --pre-set $PRE --transfer-set $TR || echo "fig4.py stopped: exit $?"
if [ -n "${OUT:-}" ] && [ -f "$DIR/fig4-results.json" ]; then
  mkdir -p "$OUT"
  cp "$DIR/fig4-results.json" "$OUT/fig4-results-$FAMILY.json"
  tar czf "$OUT/fig4-logs-$FAMILY.tgz" -C "$DIR" "$FAMILY-logs" $(cd "$DIR" && ls -d skills 2>/dev/null)
fi
if [ -n "${CARRY:-}" ] && [ -n "${OUT:-}" ]; then  # before QBIAS/PUSH: the part a call must not lose
  $PY experiments/repro/carry.py pack "$DIR" "$OUT" --name "carry-$FAMILY" || echo "carry.py pack failed: exit $?"
fi
on_points() {  # SCRIPT NAME SECONDS POINTS: run a reproduction script on pretraining points' exports, JSON to $OUT
  local script=$1 name=$2 secs=$3 points=()
  [ -n "$4" ] && [ -n "${OUT:-}" ] && [ -d "$DIR/skills/$FAMILY-pre/points" ] || return 0
  for p in ${4//,/ }; do points+=("$DIR/skills/$FAMILY-pre/points/$p"); done
  JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$DIR/runs/xla-cache} timeout "$secs" \
    $PY "experiments/repro/$script" "${points[@]}" --json "$OUT/$name-$FAMILY.json" || echo "$script stopped: exit $?"
}
on_points qbias.py qbias "${QBIAS_S:-120}" "${QBIAS:-}"
on_points pushstats.py pushstats "${PUSH_S:-120}" "${PUSH:-}"
