#!/usr/bin/env bash
# The units of config/systemd/ under a real systemd: systemd runs as PID 1 of a throwaway PID
# and mount namespace, the units are installed as README's "On the vehicle (systemd)" says,
# and the simulated world (quadpipe-sim, as a transient unit) stands in for the devices. Checks
# what the unit files and README promise, then powers the namespaces off.
# The host keeps nothing of it: /etc, /var, /tmp and /usr/local/bin are overlays on a tmpfs,
# /run and /dev/shm are its own, /sys and /proc/sys are read-only, systemd keeps no cgroup
# accounting and runs in a cgroup of its own (removed after), and units that would touch the
# kernel's state (binfmt, udev, sysctl, modules) or wait for the network, and timers, are masked
# in its /etc. The network is the host's, as on a vehicle: the sim and mocap use config's
# loopback ports (127.0.0.1:1510/1511). (In a network namespace of its own, control's wake p99
# was 23-28 us instead of 0.06 us, in two runs on 2026-12-22; why is not known.)
#
#   cargo build --release && sudo tests/systemd_boot.sh [--seconds S]
#
# Needs root, systemd, util-linux (unshare, nsenter), iproute2 (ss), python3 and jq.
# Exit 0: every check passed.
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
bin=${QUADPIPE_BIN_DIR:-$repo/target/release}
seconds=10
while [ $# -gt 0 ]; do
    case $1 in
    --seconds) seconds=$2; shift 2 ;;
    -h | --help) sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "systemd_boot.sh: unknown argument $1 (allowed: --seconds S)" >&2; exit 2 ;;
    esac
done
[[ $seconds =~ ^[0-9]+$ ]] && [ "$seconds" -ge 3 ] ||
    { echo "systemd_boot.sh: --seconds $seconds: a whole number of seconds, at least 3" >&2; exit 2; }
[ "$(id -u)" = 0 ] || { echo "systemd_boot.sh: must run as root (it mounts and boots systemd)" >&2; exit 2; }
for tool in /lib/systemd/systemd unshare nsenter ss python3 jq; do
    command -v "$tool" >/dev/null || { echo "systemd_boot.sh: $tool not found" >&2; exit 2; }
done
for b in quadpipe quadpipe-sim quadpipe-control quadpipe-mocap quadpipe-rc quadpipe-servo quadpipe-fc; do
    [ -x "$bin/$b" ] || { echo "systemd_boot.sh: $bin/$b missing: cargo build --release (or set QUADPIPE_BIN_DIR)" >&2; exit 2; }
done

scratch=$(mktemp -d "${TMPDIR:-/tmp}/quadpipe-systemd-boot.XXXXXX")
run=$(basename "$scratch")
# systemd takes the cgroup it starts in for its root: one of its own in each hierarchy it uses.
cgroups=""
for h in /sys/fs/cgroup/systemd /sys/fs/cgroup/unified; do
    [ -e "$h/cgroup.procs" ] && mkdir "$h/$run" && cgroups="$cgroups $h/$run"
done
[ -n "$cgroups" ] || [ ! -e /sys/fs/cgroup/cgroup.procs ] || { mkdir "/sys/fs/cgroup/$run"; cgroups="/sys/fs/cgroup/$run"; }
remove_scratch() {
    rm -rf "$scratch"
    local cg _
    for cg in $cgroups; do
        # The namespace's processes die just after its PID 1: give them up to 5 s to leave.
        for _ in $(seq 50); do
            [ -z "$(find "$cg" -name cgroup.procs -exec cat {} + 2>/dev/null)" ] && break
            sleep 0.1
        done
        find "$cg" -depth -type d -exec rmdir {} + 2>/dev/null || echo "systemd_boot.sh: could not remove cgroup $cg" >&2
    done
}
trap remove_scratch EXIT
masked="systemd-binfmt.service proc-sys-fs-binfmt_misc.automount proc-sys-fs-binfmt_misc.mount
    systemd-udevd.service systemd-udevd-control.socket systemd-udevd-kernel.socket systemd-udev-trigger.service
    systemd-udev-settle.service systemd-sysctl.service systemd-modules-load.service timers.target
    systemd-networkd.service systemd-networkd-wait-online.service NetworkManager-wait-online.service"
masked=$(echo $masked)
cat >"$scratch/boot" <<EOF
#!/bin/bash
set -e
for cg in $cgroups; do echo \$\$ >"\$cg/cgroup.procs"; done
mount --make-rprivate /
mount -t tmpfs quadpipe-boot "$scratch"
mount -t tmpfs tmpfs /run
mkdir /run/quadpipe-boot
mount --bind "$scratch" /run/quadpipe-boot
for d in etc var usr/local/bin tmp; do
    n=\${d//\//_}
    mkdir -p "/run/quadpipe-boot/\$n/upper" "/run/quadpipe-boot/\$n/work"
    mount -t overlay overlay -o "lowerdir=/\$d,upperdir=/run/quadpipe-boot/\$n/upper,workdir=/run/quadpipe-boot/\$n/work" "/\$d"
done
mount -t tmpfs tmpfs /dev/shm
mount -o remount,bind,ro /sys
mount --bind /proc/sys /proc/sys
mount -o remount,bind,ro /proc/sys
for unit in $masked; do ln -sf /dev/null "/etc/systemd/system/\$unit"; done
# A quadpipe already installed on the host: neither its units, drop-ins nor state count here.
rm -rf /etc/systemd/system/quadpipe* /etc/quadpipe /var/lib/quadpipe
mkdir -p /etc/systemd/system.conf.d
printf '[Manager]\nDefaultCPUAccounting=no\nDefaultIOAccounting=no\nDefaultMemoryAccounting=no\nDefaultTasksAccounting=no\n' \
    >/etc/systemd/system.conf.d/quadpipe-boot.conf
exec env container=quadpipe-boot /lib/systemd/systemd --system --unit=basic.target --show-status=no
EOF
chmod +x "$scratch/boot"
unshare --pid --fork --mount --mount-proc --kill-child "$scratch/boot" >"$scratch/console" 2>&1 </dev/null &
unshare_pid=$!
trap 'kill -KILL "$unshare_pid" 2>/dev/null || true; wait "$unshare_pid" 2>/dev/null || true; remove_scratch' EXIT

failures=0
pass() { echo "ok    $*"; }
fail() { echo "FAIL  $*"; failures=$((failures + 1)); }
pid1=""
for _ in $(seq 100); do
    pid1=$(pgrep -P "$unshare_pid" -x systemd || true)
    [ -n "$pid1" ] && break
    sleep 0.1
done
[ -n "$pid1" ] || { echo "systemd_boot.sh: systemd did not start:"; cat "$scratch/console"; kill "$unshare_pid" 2>/dev/null || true; exit 1; }
inside() { nsenter -t "$pid1" -m -p "$@"; }
prop() { inside systemctl show "$1" -p "$2" --value; }
prop_is() { [ "$(prop "$1" "$2")" = "$3" ]; }
# Whether the cpu list $1 (as `0-1,3`) holds CPU $2.
cpu_list_has() {
    local part
    for part in ${1//,/ }; do
        [ "$2" -ge "${part%-*}" ] && [ "$2" -le "${part#*-}" ] && return 0
    done
    return 1
}
# Bounded poll: `until_true SECONDS COMMAND...`.
until_true() {
    local end=$((SECONDS + $1)); shift
    until "$@" >/dev/null 2>&1; do
        [ $SECONDS -lt $end ] || return 1
        sleep 0.1
    done
}
shutdown() {
    inside systemctl poweroff --no-block >/dev/null 2>&1 || true
    until_true 15 bash -c "! kill -0 $unshare_pid" || kill -KILL "$unshare_pid" 2>/dev/null || true
    wait "$unshare_pid" 2>/dev/null || true
    remove_scratch
}
trap shutdown EXIT

until_true 30 inside test -S /run/systemd/private ||
    { echo "systemd_boot.sh: systemd's socket did not appear in 30 s:"; cat "$scratch/console"; exit 1; }
state=$(inside timeout 60 systemctl is-system-running --wait 2>/dev/null || true)
echo "systemd $(inside systemctl --version | head -1 | cut -d' ' -f2) as PID 1 of the namespace: $state"

# README's install steps, the binaries linked in place of `cargo install --root /usr/local`.
inside bash -e -c "
    mkdir -p /etc/quadpipe
    cp -r '$repo/config/default.toml' '$repo/config/profiles' '$repo/config/world' '$repo/config/systemd/quadpipe.env' /etc/quadpipe/
    for b in '$bin'/quadpipe '$bin'/quadpipe-*; do [ -f \"\$b\" ] && [ -x \"\$b\" ] && ln -sf \"\$b\" /usr/local/bin/; done
    cp '$repo'/config/systemd/quadpipe*.service '$repo/config/systemd/quadpipe.target' /etc/systemd/system/
    systemctl daemon-reload"
inside systemd-run --quiet --unit=quadpipe-sim -p Type=notify -p EnvironmentFile=/etc/quadpipe/quadpipe.env \
    /usr/local/bin/quadpipe-sim --devices-file /run/quadpipe-sim.json ||
    { echo "systemd_boot.sh: quadpipe-sim did not start:"; inside journalctl -u quadpipe-sim --no-pager -o cat; exit 1; }
devices=$(inside cat /run/quadpipe-sim.json)
inside sed -i "s|^QUADPIPE_RC_PORT=.*|QUADPIPE_RC_PORT=$(jq -r .rc_port <<<"$devices")|
    s|^QUADPIPE_SERVO_PORT=.*|QUADPIPE_SERVO_PORT=$(jq -r .servo_port <<<"$devices")|
    s|^QUADPIPE_FC_PORT=.*|QUADPIPE_FC_PORT=$(jq -r .fc_port <<<"$devices")|" /etc/quadpipe/quadpipe.env

services="quadpipe-mocap quadpipe-rc quadpipe-servo quadpipe-fc quadpipe-control"
drivers="quadpipe-mocap quadpipe-rc quadpipe-servo quadpipe-fc"
if inside timeout 30 systemctl start quadpipe.target; then
    pass "systemctl start quadpipe.target returned (every Type=notify unit sent READY=1)"
else
    fail "systemctl start quadpipe.target"
fi
# Control's status line comes once a second.
until_true 3 sh -c "nsenter -t $pid1 -m -p systemctl show quadpipe-control -p StatusText --value | grep -q ." || true
for s in $services; do
    sub=$(prop $s SubState) status=$(prop $s StatusText)
    if [ "$sub" = running ] && [ -n "$status" ]; then pass "$s running: $status"; else fail "$s: $sub, status '$status'"; fi
done
control_cpu=$(sed -n '/^\[control_loop\]/,/^\[/s/^cpu *= *\([0-9]*\).*/\1/p' "$repo/config/default.toml")
cpus_here=$(inside sed -n 's/^Cpus_allowed_list:\s*//p' /proc/self/status)
if [ -z "$control_cpu" ]; then
    fail "no control_loop.cpu found in config/default.toml"
elif ! cpu_list_has "$cpus_here" "$control_cpu" || [ "$cpus_here" = "$control_cpu" ]; then
    echo "skip  the CPU checks: control's CPU $control_cpu, this machine's CPUs $cpus_here leave nothing to move"
else for s in $drivers quadpipe-sim; do
    pid=$(prop $s MainPID) on_control=""
    lists=$(inside sh -c "cat /proc/$pid/task/*/status" 2>/dev/null | sed -n 's/^Cpus_allowed_list:\s*//p' | sort -u || true)
    [ -n "$lists" ] || { fail "$s: no threads to look at (main PID '$pid')"; continue; }
    for list in $lists; do cpu_list_has "$list" "$control_cpu" && on_control="$on_control $list"; done
    if [ -z "$on_control" ]; then
        pass "$s keeps off control's CPU $control_cpu: its threads on CPUs $(echo $lists)"
    else
        fail "$s has threads that may run on control's CPU $control_cpu: CPUs$on_control"
    fi
done; fi

sleep "$seconds"
cycles=$(prop quadpipe-control StatusText | sed -n 's/^cycles \([0-9]*\).*/\1/p')
if [ -n "$cycles" ] && [ "$cycles" -ge $((seconds * 900)) ]; then
    pass "control flew $cycles cycles in ${seconds}+ s: $(prop quadpipe-control StatusText)"
else
    fail "control's cycles after ${seconds} s: '$cycles'"
fi

# Stopped by systemd, control leaves its histograms and summary in its StateDirectory; started
# again, it joins the running drivers.
inside systemctl stop quadpipe-control || fail "systemctl stop quadpipe-control"
summary=$(inside cat /var/lib/quadpipe/control/control.json 2>/dev/null || true)
if [ -n "$summary" ] && inside test -s /var/lib/quadpipe/control/control.hlog; then
    pass "control's run in /var/lib/quadpipe/control: $(jq -c '{cycles, deadline_misses, picks: .final_state.picks,
        compute_p99_ns: .compute.p99_ns, cycle_p99_ns: .cycle.p99_ns, wake_p99_ns: .wake_lateness.p99_ns, rt}' <<<"$summary")"
else
    fail "no control.json / control.hlog in /var/lib/quadpipe/control after stopping control"
fi
if inside timeout 15 systemctl start quadpipe-control && prop_is quadpipe-control SubState running; then
    pass "quadpipe-control started again beside the running drivers"
else
    fail "quadpipe-control did not start again: $(prop quadpipe-control SubState)"
fi

fc_handovers() { inside journalctl -u quadpipe-fc --no-pager -o cat | grep 'control -> rc_passthrough' || true; }
handed_over_again() { [ "$(fc_handovers | wc -l)" -gt "$handovers_before" ]; }

# Control stopped (SIGSTOP): alive but silent. systemd's watchdog (WatchdogSec=) kills it, it
# is not restarted, and the flight controller hands the sticks to the pilot; then it is
# started again, for the checks below.
handovers_before=$(fc_handovers | wc -l)
inside systemctl kill -s STOP quadpipe-control || fail "systemctl kill -s STOP quadpipe-control"
until_true 10 prop_is quadpipe-control ActiveState failed || true
if [ "$(prop quadpipe-control Result)" = watchdog ] && [ "$(prop quadpipe-control NRestarts)" = 0 ]; then
    pass "quadpipe-control stopped with SIGSTOP: killed by systemd's watchdog ($(prop quadpipe-control WatchdogUSec)), not restarted"
else
    fail "quadpipe-control stopped: $(prop quadpipe-control ActiveState), result $(prop quadpipe-control Result), NRestarts $(prop quadpipe-control NRestarts)"
fi
if until_true 2 handed_over_again; then
    pass "quadpipe-fc: $(fc_handovers | tail -1)"
else
    fail "quadpipe-fc never switched to RC passthrough after control stopped"
fi
inside systemctl reset-failed quadpipe-control || true
if inside timeout 15 systemctl start quadpipe-control && prop_is quadpipe-control SubState running; then
    pass "quadpipe-control started again after its watchdog"
else
    fail "quadpipe-control did not start again after its watchdog: $(prop quadpipe-control SubState)"
fi

# A driver stopped (SIGSTOP) no longer feeds its watchdog: systemd kills it and, as on a
# failure, restarts it.
inside systemctl kill -s STOP quadpipe-servo || fail "systemctl kill -s STOP quadpipe-servo"
servo_back() { prop_is quadpipe-servo NRestarts 1 && prop_is quadpipe-servo SubState running; }
servo_watchdog() { inside journalctl -u quadpipe-servo --no-pager -o cat | grep -m1 -i 'watchdog timeout' || true; }
if until_true 15 servo_back && [ -n "$(servo_watchdog)" ]; then
    pass "quadpipe-servo stopped with SIGSTOP: '$(servo_watchdog)', restarted (NRestarts 1), running"
else
    fail "quadpipe-servo stopped: NRestarts $(prop quadpipe-servo NRestarts), $(prop quadpipe-servo SubState), journal: '$(servo_watchdog)'"
fi

# A driver killed is restarted a second later, and its stream resumes.
inside systemctl kill -s KILL quadpipe-mocap || fail "systemctl kill quadpipe-mocap"
mocap_back() { prop_is quadpipe-mocap NRestarts 1 && prop_is quadpipe-mocap SubState running; }
if until_true 10 mocap_back; then
    pass "quadpipe-mocap killed with SIGKILL: restarted (NRestarts 1), running"
else
    fail "quadpipe-mocap after SIGKILL: NRestarts $(prop quadpipe-mocap NRestarts), $(prop quadpipe-mocap SubState)"
fi
poses=$(inside /usr/local/bin/quadpipe spy --instance main --seconds 2 --json 2>/dev/null |
    jq '.topics["mocap/pose"].received // empty' 2>/dev/null || true)
if [ -n "$poses" ] && [ "$poses" -gt 100 ]; then
    pass "mocap/pose flows again: $poses poses in 2 s (quadpipe spy)"
else
    fail "mocap/pose after the restart: '$poses' poses in 2 s"
fi

# Control killed: not restarted; the flight controller hands the sticks to the pilot; the
# drivers keep running.
handovers_before=$(fc_handovers | wc -l)
inside systemctl kill -s KILL quadpipe-control || fail "systemctl kill quadpipe-control"
until_true 5 prop_is quadpipe-control ActiveState failed || true
if [ "$(prop quadpipe-control ActiveState)" = failed ] && [ "$(prop quadpipe-control NRestarts)" = 0 ]; then
    pass "quadpipe-control killed with SIGKILL: failed, not restarted"
else
    fail "quadpipe-control after SIGKILL: $(prop quadpipe-control ActiveState), NRestarts $(prop quadpipe-control NRestarts)"
fi
if until_true 2 handed_over_again; then
    pass "quadpipe-fc: $(fc_handovers | tail -1)"
else
    fail "quadpipe-fc never switched to RC passthrough after control died"
fi
# Its ExecStopPost= (puts back a CPU it left out of idle states; /sys is read-only here, so
# control held none and there is nothing to put back) ran after the kill, and succeeded.
stop_post=$(prop quadpipe-control ExecStopPost)
if [[ $stop_post == *--put-back-idle-limits* && $stop_post =~ code=exited\ \;\ status=0[\ /] ]]; then
    pass "quadpipe-control's ExecStopPost ran after the kill: ${BASH_REMATCH[0]% }"
else
    fail "quadpipe-control's ExecStopPost after the kill: $stop_post"
fi
sleep 1
for s in $drivers; do
    [ "$(prop $s SubState)" = running ] && pass "$s still running without control" || fail "$s: $(prop $s SubState) after control died"
done

# A bad configuration (exit 2) is not restarted.
inside bash -c 'mkdir -p /run/systemd/system/quadpipe-rc.service.d &&
    printf "[Service]\nExecStart=\nExecStart=/usr/local/bin/quadpipe-rc --port \${QUADPIPE_RC_PORT} --config /etc/quadpipe/missing.toml\n" \
        >/run/systemd/system/quadpipe-rc.service.d/bad.conf &&
    systemctl daemon-reload' || fail "writing quadpipe-rc's drop-in"
inside systemctl restart quadpipe-rc >/dev/null 2>&1 || true
until_true 5 prop_is quadpipe-rc ActiveState failed || true
if [ "$(prop quadpipe-rc ActiveState)" = failed ] && [ "$(prop quadpipe-rc ExecMainStatus)" = 2 ]; then
    sleep 2
    restarts=$(prop quadpipe-rc NRestarts)
    [ "$restarts" = 0 ] && pass "quadpipe-rc with a missing config: exit 2, failed, not restarted" ||
        fail "quadpipe-rc exit 2 restarted $restarts times"
else
    fail "quadpipe-rc with a missing config: $(prop quadpipe-rc ActiveState), exit $(prop quadpipe-rc ExecMainStatus)"
fi
inside bash -c 'rm -r /run/systemd/system/quadpipe-rc.service.d && systemctl daemon-reload && systemctl reset-failed quadpipe-rc' ||
    fail "removing quadpipe-rc's drop-in"

# A driver that fails at once (exit 1) runs 3 times in all (2 restarts) and is then left
# failed, as the unit comment says (systemd 252 counts the refused third restart in NRestarts
# and keeps Result=exit-code): mocap, its listen port held by another socket.
inside systemctl stop quadpipe-mocap || fail "systemctl stop quadpipe-mocap"
inside systemctl reset-failed quadpipe-mocap || true
inside systemd-run --quiet --unit=quadpipe-boot-port-holder python3 -c \
    'import socket, time; s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 1511)); time.sleep(60)' ||
    fail "starting a socket on mocap's port"
until_true 5 sh -c "nsenter -t $pid1 -m -p ss -uln | grep -q 127.0.0.1:1511" || true
inside systemctl start quadpipe-mocap >/dev/null 2>&1 || true
mocap_journal() { inside journalctl -u quadpipe-mocap --no-pager -o cat; }
gave_up() { mocap_journal | grep -q 'Start request repeated too quickly'; }
until_true 10 gave_up || true
sleep 2
runs=$(mocap_journal | grep -c 'cannot bind UDP 127.0.0.1:1511' || true)
if gave_up && [ "$runs" = 3 ] && prop_is quadpipe-mocap ActiveState failed; then
    pass "quadpipe-mocap failing at once: ran $runs times (2 restarts), then 'Start request repeated too quickly', left failed"
else
    fail "quadpipe-mocap failing at once: ran $runs times, $(prop quadpipe-mocap ActiveState), NRestarts $(prop quadpipe-mocap NRestarts)"
    inside journalctl -u quadpipe-mocap -n 20 --no-pager -o short-monotonic | sed 's/^/      /'
fi
inside systemctl stop quadpipe-boot-port-holder >/dev/null 2>&1 || true

# Stopped, the last process of the instance leaves nothing in shared memory.
inside systemctl stop quadpipe.target quadpipe-sim || fail "systemctl stop quadpipe.target quadpipe-sim"
# What the namespace wrote in /tmp is the overlay's upper layer (the host's files are below it).
left=$(inside sh -c "ls /dev/shm; find /run/quadpipe-boot/tmp/upper/iceoryx2 -type f 2>/dev/null; true" | tr '\n' ' ')
[ -z "${left// /}" ] && pass "stopped: nothing left in /dev/shm or /tmp/iceoryx2" || fail "left after stopping: $left"

if [ $failures = 0 ]; then echo "systemd_boot.sh: every check passed"; else echo "systemd_boot.sh: $failures check(s) failed"; fi
[ $failures = 0 ]
