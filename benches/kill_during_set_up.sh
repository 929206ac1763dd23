#!/bin/bash
# A process killed during its set-up (README, "The two commands"): `quadpipe-control --no-rt`
# SIGKILLed KILLS times at a random instant of its first 35 ms (its set-up takes 20-30 ms
# here), each time followed by `quadpipe check --clean` on the instance, which counts what was
# left and what stayed after the clean; then KILLS more with nothing cleaned between, and a 3 s
# `quadpipe up` on what they left, which must fly and leave nothing.
#
#   cargo build --release && benches/kill_during_set_up.sh [KILLS]   # default 300
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${QUADPIPE_BIN_DIR:-target/release}   # or target/test-release, the tests' build
kills=${1:-300}
instance=killsetup$$
python3 - "$bin" "$instance" "$kills" <<'PY'
import collections, json, os, random, signal, subprocess, sys, time
bin, instance, kills = sys.argv[1], sys.argv[2], int(sys.argv[3])
random.seed(1)
def left():
    return sum(f.startswith(f"qp_{instance}_") for root in ("/dev/shm", "/tmp/iceoryx2")
               for _, _, files in os.walk(root) for f in files)
def kill_one():
    child = subprocess.Popen([f"{bin}/quadpipe-control", "--no-rt", "--quiet", "--instance", instance,
                              "--duration", "5"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(random.uniform(0, 0.035))
    child.send_signal(signal.SIGKILL)
    child.wait()
verdicts, before, after = collections.Counter(), [], []
for _ in range(kills):
    kill_one()
    before.append(left())
    out = subprocess.run([f"{bin}/quadpipe", "check", "--instance", instance, "--clean", "--json"],
                         capture_output=True, text=True, timeout=60).stdout
    verdicts[[c for c in json.loads(out)["checks"] if c["check"] == "instance"][0]["verdict"]] += 1
    after.append(left())
print(f"{kills} kills, each cleaned: files left by a kill {min(before)}-{max(before)}; after --clean "
      f"{min(after)}-{max(after)}, nothing in {after.count(0)} of {kills}; instance verdicts {dict(verdicts)}")
for _ in range(kills):
    kill_one()
print(f"{kills} kills, none cleaned between: {left()} files left")
up = subprocess.run([f"{bin}/quadpipe", "up", "--instance", instance, "--mission", "hover", "--duration", "3",
                     "--quiet", "--json"], capture_output=True, text=True, timeout=120)
summary = json.loads(up.stdout) if up.stdout.strip() else {}
notes = [l for l in up.stderr.splitlines() if l.startswith("up: removed") or "warning" in l]
print(f"then up: exit {up.returncode}, result {summary.get('result')}, leftover {summary.get('leftover_resources')}")
for note in notes:
    print("  " + note)
PY
