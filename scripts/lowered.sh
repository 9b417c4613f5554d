#!/usr/bin/env bash
# Run COMMAND in a scheduling session of its own and lower its CPU share to PRIORITY (0-19)
# once a process whose command line matches PATTERN runs in it, so that a background job
# takes only what other work leaves, but starts at the normal share.
#
#   scripts/lowered.sh PRIORITY PATTERN -- COMMAND [ARG...]
#   scripts/lowered.sh 19 'ray::run_shard' -- cap-generate motion=... samples=... out=...
#
# Why not lower it from the start: on Linux with `kernel.sched_autogroup_enabled=1` (the
# default of most distributions) each session is one autogroup and the groups share the cores
# equally, whatever the nice of their processes (docs/benchmarks.md, "CPU shares of two
# background runs"). A group at nice 19 beside one that keeps both cores busy gets about 2 %
# of a core, and Ray's node start-up, which waits a fixed 30 s for its raylet, then fails
# ("The current node timed out during startup"; seen 2026-12-24 with the palm labelling). So
# the group is lowered only once PATTERN (e.g. Ray's labelling workers, `ray::run_shard`)
# shows that start-up is over. Then the autogroup's nice is set (`/proc/<pid>/autogroup`),
# and each process of the session is reniced to at least PRIORITY (which orders them where
# autogroups are off). Raising the share again needs root.
#
# The exit status is COMMAND's. TERM, INT or HUP to this script are passed on to every process
# of COMMAND's session (Ray's workers included), so stopping this script stops the job.
set -uo pipefail

if [[ $# -lt 4 || "$3" != "--" ]]; then
  echo "usage: $0 PRIORITY PATTERN -- COMMAND [ARG...]" >&2
  exit 2
fi
priority="$1"
pattern="$2"
shift 3
if ! [[ "$priority" =~ ^[0-9]+$ && "$priority" -le 19 ]]; then
  echo "error: PRIORITY must be an integer from 0 (the default share) to 19 (the least), got '$priority'" >&2
  exit 2
fi
if [[ -z "$pattern" ]]; then
  echo "error: PATTERN is empty; give a part of the command line of a process that runs once start-up is over" >&2
  exit 2
fi

# A background job of a script is no process-group leader, so setsid runs COMMAND itself (no
# fork): $! is COMMAND, the leader of its new session.
setsid "$@" &
job=$!
forward() {
  pkill "-$1" -s "$job" 2>/dev/null
}
trap 'forward TERM' TERM
trap 'forward INT' INT
trap 'forward HUP' HUP

lowered=0
while kill -0 "$job" 2>/dev/null; do
  if [[ "$lowered" == 0 ]] && pgrep -s "$job" -f -- "$pattern" >/dev/null; then
    lowered=1
    if [[ -w "/proc/$job/autogroup" ]]; then
      echo "$priority" >"/proc/$job/autogroup" 2>/dev/null
    fi
    for pid in $(pgrep -s "$job"); do
      renice -n "$priority" -p "$pid" >/dev/null 2>&1
    done
    echo "$(date -u +%FT%TZ) lowered to $priority: $(cat "/proc/$job/autogroup" 2>/dev/null || echo 'no autogroup')" >&2
  fi
  sleep 1
done
wait "$job"
