#!/usr/bin/env bash
# Run COMMAND; while it exits with STATUS and tries remain, wait PAUSE_S seconds and run it
# again. For a step of an unattended job that fails for a while and resumes when run again,
# e.g. `cap-generate`, which exits 75 (EX_TEMPFAIL) when Ray's node did not start within
# Ray's fixed 30 s on a busy machine (docs/benchmarks.md, 2026-12-25).
#
#   scripts/retry.sh TRIES PAUSE_S STATUS -- COMMAND [ARG...]
#   scripts/retry.sh 3 120 75 -- cap-generate motion=... samples=... out=...
#
# The exit status is COMMAND's last. Any other status than STATUS (success included) ends at
# once; a stop (TERM) of COMMAND is such a status.
set -uo pipefail

if [[ $# -lt 5 || "$4" != "--" ]]; then
  echo "usage: $0 TRIES PAUSE_S STATUS -- COMMAND [ARG...]" >&2
  exit 2
fi
tries="$1"
pause="$2"
retry_status="$3"
shift 4
for name in tries pause retry_status; do
  if ! [[ "${!name}" =~ ^[0-9]+$ ]]; then
    echo "error: ${name^^} must be a whole number, got '${!name}'" >&2
    exit 2
  fi
done
if [[ "$tries" -lt 1 ]]; then
  echo "error: TRIES must be at least 1, got '$tries'" >&2
  exit 2
fi
if [[ "$retry_status" -lt 1 || "$retry_status" -gt 255 ]]; then
  echo "error: STATUS must be an exit status from 1 to 255, got '$retry_status'" >&2
  exit 2
fi

try=1
while true; do
  "$@"
  status=$?
  if [[ "$status" -ne "$retry_status" || "$try" -ge "$tries" ]]; then
    exit "$status"
  fi
  echo "$(date -u +%FT%TZ) retry.sh: exit $status (try $try of $tries); again in ${pause} s: $1" >&2
  sleep "$pause"
  try=$((try + 1))
done
