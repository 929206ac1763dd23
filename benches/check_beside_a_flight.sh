#!/bin/bash
# What `quadpipe check` costs a flight it runs beside (docs/realtime.md, "A check beside a
# flight"): alternating 20 s hover flights of `quadpipe up`, with nothing beside them, with
# `quadpipe kin` (the same binary, no probes) 80 times beside them, and with `quadpipe check`
# 80 times beside them, one every 0.2 s from 3 s in. One line per flight: its deadline misses
# over all stages, and of them compute's (over 2 µs, on control's CPU).
#
#   cargo build --release && benches/check_beside_a_flight.sh [ROUNDS]   # default 3
set -euo pipefail
cd "$(dirname "$0")/.."
quadpipe=target/release/quadpipe
rounds=${1:-3}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
for round in $(seq "$rounds"); do
  for beside in nothing kin check; do
    case $beside in
      kin) command=("$quadpipe" kin ik 0 0 -0.2 --json) ;;
      check) command=("$quadpipe" check --json) ;;
      *) command=() ;;
    esac
    pid=
    if [ ${#command[@]} -gt 0 ]; then
      (sleep 3; for _ in $(seq 80); do "${command[@]}" > /dev/null 2>&1 || true; sleep 0.2; done) &
      pid=$!
    fi
    "$quadpipe" up --mission hover --duration 20 --quiet --json > "$out/up.json" 2> /dev/null
    [ -n "$pid" ] && wait "$pid"
    python3 - "$beside" "$round" "$out/up.json" <<'PY'
import json, sys
beside, n, path = sys.argv[1:]
d = json.load(open(path))
us = lambda stage: d[stage]["p99_ns"] / 1000
misses = lambda stage: d[stage]["deadline_misses"]
print(f"round {n} {beside:7} misses {d['deadline_misses']:5} (compute {misses('compute'):5})  "
      f"wake p99 {us('wake_lateness'):6.2f} µs  "
      f"compute p99 {us('compute'):5.2f} µs  cycle p99 {us('cycle'):5.2f} µs")
PY
  done
done
