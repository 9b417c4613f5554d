#!/usr/bin/env bash
# Keep a data folder's finished files in a local git repository, committed every INTERVAL
# seconds (default 300), so that a machine that comes back with only the contents of git
# repositories (as this project's machines have, twice: docs/benchmarks.md, data set v6) still
# has the shards, manifests and MLflow store. Not needed by the pipeline; a plain copy or a
# cluster file system does the same job.
#
#   nohup setsid scripts/snapshot_data.sh /work/data/capture-v6 >> snapshot.log 2>&1 &
#
# Shards appear under their final names only once complete (capgen.shards writes `.tmp-*`
# files and renames them), so a snapshot never holds half a shard. The frozen clone `code/` (a
# repository of its own), temporary files and the drivers' `.capgen.lock` files are ignored. The MLflow store `mlflow.db` is
# written while generation runs, so it is not committed itself: each snapshot commits a
# consistent copy, `mlflow-snapshot.db` (SQLite's online backup); restore by copying it back.
# Failures (a stale index.lock, a full disk) are printed to stderr and retried next interval.
set -uo pipefail
unset GIT_DIR GIT_WORK_TREE GIT_INDEX_FILE

if [[ $# -lt 1 || $# -gt 2 ]]; then
  echo "usage: $0 DATA_ROOT [INTERVAL_S]" >&2
  exit 2
fi
root="$1"
interval="${2:-300}"
if [[ ! -d "$root" ]]; then
  echo "error: DATA_ROOT '$root' is not a folder: pass the data folder that generation writes" >&2
  exit 2
fi
if [[ ! "$interval" =~ ^[1-9][0-9]*$ ]]; then
  echo "error: INTERVAL_S '$interval' is not a positive whole number of seconds" >&2
  exit 2
fi
cd "$root" || exit 2
if [[ ! -d .git ]]; then
  git init --quiet . || exit 1
fi
for pattern in 'code/' 'code' '.tmp*' '.capgen.lock' '*.db.tmp' 'mlflow.db' 'mlflow.db-*'; do
  grep -qxF -- "$pattern" .gitignore 2>/dev/null || printf '%s\n' "$pattern" >> .gitignore
done
# an older snapshot may have committed the live store itself: keep the file, stop tracking it
git rm --cached --quiet --ignore-unmatch mlflow.db >/dev/null || true
identity=(-c "user.name=capture-planner data" -c "user.email=data@localhost")

snapshot() {
  if [[ -f mlflow.db ]]; then
    rm -f mlflow-snapshot.db.tmp
    if python3 - <<'PY'; then
import sqlite3
source = sqlite3.connect("file:mlflow.db?mode=ro", uri=True)
target = sqlite3.connect("mlflow-snapshot.db.tmp")
source.backup(target)
target.close()
source.close()
PY
      mv -f mlflow-snapshot.db.tmp mlflow-snapshot.db
    else
      echo "snapshot: could not copy mlflow.db in $root" >&2
      rm -f mlflow-snapshot.db.tmp
    fi
  fi
  git add -A . || { echo "snapshot: git add failed in $root" >&2; return; }
  if ! git diff --cached --quiet; then
    git "${identity[@]}" commit --quiet -m "snapshot $(date -u +%FT%TZ)" \
      || echo "snapshot: git commit failed in $root" >&2
  fi
}

while true; do
  snapshot
  sleep "$interval"
done
