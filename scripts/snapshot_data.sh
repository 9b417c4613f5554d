#!/usr/bin/env bash
# Keep a data folder's finished files in a local git repository, committed every INTERVAL
# seconds (default 300), so that a machine that comes back with only the contents of git
# repositories (as this project's machines have, twice: docs/benchmarks.md, data set v6) still
# has the shards, manifests and MLflow store. Not needed by the pipeline; a plain copy or a
# cluster file system does the same job.
#
#   nohup setsid scripts/snapshot_data.sh /work/data/capture-v6 >/dev/null 2>&1 &
#
# Shards appear under their final names only once complete (capgen.shards writes
# `.tmp-*` files and renames them), so a snapshot never holds half a shard; `code/` (the frozen
# clone, a repository of its own) and temporary files are ignored.
set -euo pipefail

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
cd "$root"
if [[ ! -d .git ]]; then
  git init --quiet .
  git config user.name "capture-planner data"
  git config user.email "data@localhost"
fi
[[ -f .gitignore ]] || printf 'code/\n.tmp*\n' > .gitignore
while true; do
  git add -A . >/dev/null 2>&1 || true
  git commit --quiet -m "snapshot $(date -u +%FT%TZ)" >/dev/null 2>&1 || true
  sleep "$interval"
done
