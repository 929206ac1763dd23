#!/bin/bash
# What runs on the other CPU does to control's (docs/realtime.md, "A check beside a flight"):
# alternating 10 s runs of `quadpipe bench noise` (a thread spinning on control's CPU with
# control's settings, timing every interruption), with nothing beside it, with `quadpipe check`
# 45 times beside it (one every 0.2 s from 0.5 s in), with the same check started on CPU 0 only
# (`taskset -c 0`, so it never touches control's CPU), and with a shell busy loop on CPU 0 for
# 0.15 s the same 45 times (load and nothing else). One line per run: interruptions a second,
# their p99 and the longest, and the ticks the hypervisor stole from control's CPU meanwhile
# (/proc/stat's steal column, in 10 ms ticks).
#
#   cargo build --release && benches/noise_beside_check.sh [ROUNDS]   # default 4
set -euo pipefail
cd "$(dirname "$0")/.."
quadpipe=target/release/quadpipe
rounds=${1:-4}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
steal() { awk -v cpu="cpu$1" '$1 == cpu { print $9 }' /proc/stat; }
cpu=$("$quadpipe" bench noise --seconds 0.1 --json 2> /dev/null | python3 -c 'import json, sys; print(json.load(sys.stdin)["cpu"])')
for round in $(seq "$rounds"); do
  for beside in nothing check check_cpu0 busy_cpu0; do
    case $beside in
      check) command=("$quadpipe" check --json) ;;
      check_cpu0) command=(taskset -c 0 "$quadpipe" check --json) ;;
      busy_cpu0) command=(taskset -c 0 timeout 0.15 sh -c 'while :; do :; done') ;;
      *) command=() ;;
    esac
    before=$(steal "$cpu")
    pid=
    if [ ${#command[@]} -gt 0 ]; then
      (sleep 0.5; for _ in $(seq 45); do "${command[@]}" > /dev/null 2>&1 || true; sleep 0.2; done) &
      pid=$!
    fi
    "$quadpipe" bench noise --seconds 10 --json > "$out/noise.json" 2> /dev/null
    [ -n "$pid" ] && wait "$pid"
    stolen=$(( $(steal "$cpu") - before ))
    python3 - "$beside" "$round" "$out/noise.json" "$stolen" <<'PY'
import json, sys
beside, n, path, stolen = sys.argv[1:]
d = json.load(open(path))
i = d["interruptions"]
print(f"round {n} {beside:10} CPU {d['cpu']}: {d['per_second']:5.0f} interruptions/s  p99 {i['p99_ns'] / 1000:5.1f} µs  "
      f"longest {i['max_ns'] / 1000:7.1f} µs  stolen {stolen} ticks")
PY
  done
done
