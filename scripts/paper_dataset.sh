#!/usr/bin/env bash
# Build (or resume) the paper-scale data set: a 5,000-sample test set (seed 1000) and a
# 100,000-sample training set (seed 0) per capture motion, labelled by a frozen clone of this
# repository so that the labels of one data set all come from one commit.
#
#   scripts/paper_dataset.sh DATA_ROOT [REV [REUSE_ROOT]]   # REV defaults to this checkout's HEAD
#   nohup setsid scripts/paper_dataset.sh /work/data/capture-v10 a874375 \
#     >> /work/data/capture-v10/run.log 2>&1 < /dev/null &      # the data set of labeler v10
#
# With REUSE_ROOT (a data set of the same samples labelled with a smaller iteration budget,
# e.g. an earlier run of this script), each step passes reuse=REUSE_ROOT/<split>: only the
# rows whose label the budget below can change are labelled again (capgen/reuse.py), and the
# shards REUSE_ROOT lacks are labelled in full.
#
# MOTIONS (environment, optional, space-separated) keeps only those motions' steps, e.g.
# `MOTIONS="one_step_palm_same one_step_palm_opposite"` (labeler v9 changed only the one-step
# foot's labels, and its data set was `MOTIONS=one_step_foot scripts/paper_dataset.sh
# /work/data/capture-v9 REV`). A one-step foot data set labelled with labeler v10's swing
# weight retries cannot be a REUSE_ROOT (capgen/reuse.py).
#
# PRIORITY (environment, optional, 0-19) lowers each step's CPU share beside other work, e.g.
# `PRIORITY=19` for a data set that should only take what another background run leaves: each
# step runs through scripts/lowered.sh, in a scheduling session (autogroup) of its own, lowered
# to PRIORITY once its labelling workers run (Ray's start-up fails when starved from the start;
# lowered.sh says why). Stopping this script stops the step. A step that exits 75 (Ray's
# node did not start on a busy machine; cap-generate says so) is run again
# (scripts/retry.sh).
#
# Layout: DATA_ROOT/code (the clone at REV with its own .venv), DATA_ROOT/{test,train}/<motion>/,
# DATA_ROOT/mlflow.db (experiment capgen). Every step is resumable: rerun the same command after
# a kill or a lost machine and only the missing shards are labelled. A clone at another commit
# than REV is refused (a data set must not mix labeler versions).
set -euo pipefail

if [[ $# -lt 1 || $# -gt 3 ]]; then
  echo "usage: $0 DATA_ROOT [REV [REUSE_ROOT]]" >&2
  exit 2
fi
priority="${PRIORITY:-}"
if [[ -n "$priority" ]] && ! [[ "$priority" =~ ^[0-9]+$ && "$priority" -le 19 ]]; then
  echo "error: PRIORITY must be an integer from 0 (the default share) to 19 (the least), got '$priority'" >&2
  exit 2
fi
reuse_root=""
if [[ $# -eq 3 ]]; then
  reuse_root="$(cd "$3" && pwd)" || { echo "error: REUSE_ROOT $3 is not a folder" >&2; exit 2; }
fi
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
root="$(mkdir -p "$1" && cd "$1" && pwd)"
rev="$(git -C "$here" rev-parse --verify "${2:-HEAD}^{commit}")"
code="$root/code"

if [[ ! -d "$code/.git" ]]; then
  git clone --quiet --no-local --no-checkout "$here" "$code"
fi
# A clone with nothing checked out yet (this run's, or one stopped right after cloning) gets
# REV now; one with files is judged below.
if [[ -z "$(git -C "$code" ls-files | head -1)" ]]; then
  git -C "$code" checkout --quiet --detach "$rev"
fi
have="$(git -C "$code" rev-parse HEAD)"
if [[ "$have" != "$rev" ]]; then
  echo "error: $code is at ${have:0:7}, not ${rev:0:7}; use another DATA_ROOT for another commit" >&2
  exit 2
fi
make -C "$code" venv >/dev/null

py="$code/.venv/bin/python"
runner=()
if [[ -n "$priority" ]]; then
  runner=(bash "$here/scripts/lowered.sh" "$priority" "ray::run_shard" --)
fi
# The optimiser's iteration budget of this data set (labeler v8, docs/results.md): iterating
# on while a torque is over its limit or the consensus is within 5 tolerances, up to 20
# iterations, turns 34 of the one-step foot's 110 torque_limit test rows (67 of its 394
# torque_limit, no_consensus and kinematics_unreachable rows) and 30 of the first 40
# same-side palm torque_limit rows into captures that pass every check.
budget=(max_iterations=20 torque_slack=10 consensus_slack=5)
tracking="sqlite:///$root/mlflow.db"
# Each motion's test set before its training set. The palms first: their shipped models are
# trained on the fewest rows (models/README.md; the one-step foot's and zero-step's on whole
# earlier-labeler sets), and their training sets are the longest (10-14 h each on two cores
# from scratch). Then the one-step foot (about 6 h from scratch) and zero-step (about 1.5 h).
# A machine that comes back without the data folder (it has happened five times, the last on
# 2026-12-23) costs least in this order.
steps=(
  "test one_step_palm_same 1000 5000"
  "test one_step_palm_opposite 1000 5000"
  "train one_step_palm_same 0 100000"
  "train one_step_palm_opposite 0 100000"
  "test one_step_foot 1000 5000"
  "train one_step_foot 0 100000"
  "test zero_step 1000 5000"
  "train zero_step 0 100000"
)
known=" "
for step in "${steps[@]}"; do
  read -r _ motion _ _ <<<"$step"
  known+="$motion "
done
for name in ${MOTIONS:-}; do
  if [[ "$known" != *" $name "* ]]; then
    echo "error: MOTIONS names '$name', which is no motion of this script's steps" >&2
    exit 2
  fi
done
cd "$root"
for step in "${steps[@]}"; do
  read -r split motion seed samples <<<"$step"
  if [[ -n "${MOTIONS:-}" && " $MOTIONS " != *" $motion "* ]]; then
    continue
  fi
  echo "$(date -u +%FT%TZ) $split $motion: $samples samples, seed $seed, code ${rev:0:7}"
  reuse=()
  if [[ -n "$reuse_root" && -d "$reuse_root/$split/$motion" ]]; then
    reuse=(reuse="$reuse_root/$split")
  fi
  # A step whose Ray node did not start (exit 75, a busy machine) is tried up to 3 times in
  # all, 2 min apart; each try resumes where the last stood.
  bash "$here/scripts/retry.sh" 3 120 75 -- \
    "${runner[@]}" "$py" -m workflows.generate motion="$motion" samples="$samples" seed="$seed" \
    out="$root/$split" mlflow.tracking_uri="$tracking" "${budget[@]}" "${reuse[@]}"
  # Validate this motion only: a later motion of the same split may be partial.
  "$py" -m workflows.validate out="$root/$split/$motion"
done
echo "$(date -u +%FT%TZ) done"
