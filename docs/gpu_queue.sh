#!/usr/bin/env bash
# Fill one GPU job: run the steps of QUEUE (a file; lines "EST NAME COMMAND...", EST the seconds
# the step is expected to take, '#' lines ignored) in order, each only if it still fits in LIMIT
# seconds (default 560) since the job began; a step that does not fit is skipped and a smaller
# later one may run. A step that exits 0 is recorded in runs/gpu/queue.done and skipped by the
# next job on the same machine, so the same queue is sent until every step is done.
# Usage: LIMIT=560 bash docs/gpu_queue.sh QUEUE
set -uo pipefail
queue=${1:-}
[ -f "$queue" ] || { echo "error: QUEUE='$queue' is invalid: allowed a file of lines 'EST NAME COMMAND...'" >&2; exit 2; }
[[ "${LIMIT:=560}" =~ ^[1-9][0-9]*$ ]] || { echo "error: LIMIT='$LIMIT' is invalid: allowed whole seconds >= 1" >&2; exit 2; }
# every line is checked before anything runs or is written
while read -r est name rest; do
  [[ -z "$est" || "$est" == \#* ]] && continue
  [[ "$est" =~ ^[0-9]+$ && "$name" =~ ^[A-Za-z0-9_-]+$ && -n "$rest" ]] \
    || { echo "error: queue line '$est $name $rest' is invalid: allowed 'EST NAME COMMAND...' (EST whole seconds, NAME letters, digits, '-', '_')" >&2; exit 2; }
done < "$queue"
t0=$(date +%s)
done_file=runs/gpu/queue.done; mkdir -p runs/gpu; touch "$done_file"
while read -r est name rest; do
  [[ -z "$est" || "$est" == \#* ]] && continue
  grep -qx "$name" "$done_file" && continue
  left=$(( LIMIT - ($(date +%s) - t0) ))
  if [ "$left" -lt "$est" ]; then echo "skip $name (est $est s, left $left s)"; continue; fi
  echo "== $name (est $est s, left $left s) $(date +%T)"
  s=$(date +%s); bash -c "$rest" </dev/null; rc=$?
  echo "== $name rc $rc in $(( $(date +%s) - s )) s"
  [ "$rc" = 0 ] && echo "$name" >> "$done_file"
  [ -n "${OUT:-}" ] && cp "$done_file" "$OUT/queue.done"
done < "$queue"
exit 0
