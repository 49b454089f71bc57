#!/bin/bash
# regenctl under a real systemd: boots systemd as PID 1 in a container over this machine's own
# root (bound read-only, an overlay on a tmpfs on top: nothing on the host changes), installs the
# project the way docs/deployment.md says, and checks the service as an operator would:
#
#   1. the bench unit turns active through READY=1 (and how long that took)
#   2. `sudo -u regenctl regenctl status` answers (the socket is where the unit puts it)
#   3. `systemctl reload` exits 0 when the new file was applied ...
#   4. ... and non-zero when it was rejected; `journalctl -p err -u` lists that error; the
#      entries are under SYSLOG_IDENTIFIER=regenctl with their fields searchable (EVENT=...)
#   5. `kill -STOP` makes the watchdog fire, systemd restarts the unit, and the rows the failed
#      run had written are still on disk
#   6. `systemctl stop` takes under 2 s, with the rheostat parked
#   7. a bad config exits 78 (EX_CONFIG) and does not restart in a loop
#   8. the vehicle unit waits for can0 (there is none in the container)
#
# Usage (root; needs systemd-nspawn: apt-get install systemd-container):
#   tests/systemd/nspawn.sh [PROJECT_DIR]        (default: this checkout)
# Exit status 0 when every check passed. Not part of `make test` (it takes a few minutes).
set -uo pipefail

SRC=$(cd "${1:-$(dirname "$0")/../..}" && pwd)
UNIT=regenctl-bench
if [ "$(id -u)" != 0 ]; then echo "nspawn.sh: needs root" >&2; exit 2; fi
command -v systemd-nspawn >/dev/null || { echo "nspawn.sh: apt-get install systemd-container" >&2; exit 2; }
# A private mount namespace: every mount below disappears with this script.
if [ -z "${NSPAWN_SH_UNSHARED:-}" ]; then
    exec env NSPAWN_SH_UNSHARED=1 unshare -m --propagation private "$0" "$SRC"
fi

BASE=$(mktemp -d /tmp/regenctl-nspawn.XXXXXX)
lower=$BASE/lower rw=$BASE/rw merged=$BASE/merged
mkdir -p "$lower" "$rw" "$merged"
mount --bind / "$lower" && mount -o remount,bind,ro "$lower"
mount -t tmpfs -o size=6g tmpfs "$rw" && mkdir "$rw/upper" "$rw/work"
mount -t overlay overlay -o "lowerdir=$lower,upperdir=$rw/upper,workdir=$rw/work" "$merged"

FAILED=0
ok() { echo "ok:   $*"; }
bad() { echo "FAIL: $*"; FAILED=1; }
step() { echo; echo "== $*"; }

step "install (docs/deployment.md, 'Installing the service'), in a chroot of the overlay"
rm -rf "$merged/opt/regenctl" && mkdir -p "$merged/opt/regenctl/src"
tar -C "$SRC" --exclude=./.venv --exclude=./.git --exclude='*.egg-info' --exclude=./build \
    --exclude='__pycache__' --exclude=./telemetry -cf - . | tar -C "$merged/opt/regenctl/src" -xf -
mount --bind /proc "$merged/proc"; mount --bind /dev "$merged/dev"; mount --bind /sys "$merged/sys"
chroot "$merged" /bin/bash -eu -c "
    cd /opt/regenctl/src
    /usr/bin/python3 -m venv /opt/regenctl/venv   # the system's: the service user cannot run one under /root
    /opt/regenctl/venv/bin/pip install --quiet .
    ln -sf /opt/regenctl/venv/bin/regenctl /usr/local/bin/regenctl
    useradd --system --no-create-home --shell /usr/sbin/nologin --groups dialout regenctl
    mkdir -p /etc/regenctl
    cp config/regenctl-bench.yaml config/regenctl.yaml config/seat.dbc /etc/regenctl/
    regenctl check-config /etc/regenctl/regenctl-bench.yaml > /dev/null
    cp systemd/regenctl.service systemd/regenctl-bench.service /etc/systemd/system/
    command -v sudo > /dev/null || apt-get install -y -qq sudo > /dev/null 2>&1 || true
" 2>&1 | grep -v "^WARNING: Location" | tail -5
umount "$merged/proc" "$merged/dev" "$merged/sys"
[ -L "$merged/usr/local/bin/regenctl" ] && [ -x "$merged/opt/regenctl/venv/bin/regenctl" ] && ok "installed into /opt/regenctl/venv" || { bad "install"; exit 1; }

step "boot systemd as PID 1"
SYSTEMD_NSPAWN_UNIFIED_HIERARCHY=1 setsid systemd-nspawn -D "$merged" --boot -M regenctl-test \
    --register=no --keep-unit --private-network --console=passive > "$BASE/console.log" 2>&1 &
NSPAWN=$!
cleanup() {
    kill -TERM "$NSPAWN" 2>/dev/null
    for _ in $(seq 100); do kill -0 "$NSPAWN" 2>/dev/null || break; sleep 0.1; done
    kill -KILL "$NSPAWN" 2>/dev/null
}
trap cleanup EXIT
LEADER=""
for _ in $(seq 300); do
    LEADER=$(pgrep -P "$NSPAWN" -x systemd | head -1)
    [ -n "$LEADER" ] && break
    sleep 0.1
done
[ -n "$LEADER" ] || { bad "no systemd in the container"; cat "$BASE/console.log"; exit 1; }
ct() { nsenter -t "$LEADER" -m -u -i -n -p -C -- "$@"; }
state=""
for _ in $(seq 600); do  # until PID 1 answers on its bus, then until boot is over
    state=$(ct systemctl is-system-running --wait 2>/dev/null) && break
    case "$state" in running|degraded) break ;; esac
    sleep 0.1
done
ok "systemd $(ct systemctl --version | head -1 | cut -d' ' -f2) is PID 1: $state"
prop() { ct systemctl show -p "$2" --value "$1"; }
rows() { ct sh -c "cat /var/lib/regenctl/telemetry/*.csv 2>/dev/null | grep -c '^[0-9]'"; }

step "1. start: active via READY=1"
t0=$(date +%s.%N)
ct systemctl start $UNIT && t1=$(date +%s.%N)
if [ "$(prop $UNIT ActiveState)" = active ]; then
    ok "$UNIT active after $(echo "$t1 - $t0" | bc) s (systemctl start returns at READY=1)"
else
    bad "$UNIT: $(prop $UNIT ActiveState)"; ct journalctl -u $UNIT -n 20 --no-pager
fi
ct systemctl status $UNIT --no-pager | sed -n '1,4p;/Status:/p'

step "2. sudo -u regenctl regenctl status"
if out=$(ct sudo -u regenctl regenctl status 2>&1); then
    ok "answers: $(echo "$out" | grep -E '^ *mode:' | xargs)"
    echo "$out" | grep -E "mode|cycles|pid" | sed 's/^/      /'
else
    bad "status: $out"
fi

step "3. systemctl reload (applied)"
ct sed -i 's/^  gains: .*/  gains: [3000.0, -900.0]/' /etc/regenctl/regenctl-bench.yaml
if ct systemctl reload $UNIT; then
    ok "systemctl reload exit 0; $(ct journalctl -u $UNIT -o cat EVENT=reload_result -n 1 | jq -r .message 2>/dev/null || true)"
else
    bad "reload of a good file failed"
fi
gains=$(ct sudo -u regenctl regenctl status --json | jq -c .gains)
[ "$gains" = "[3000,-900]" ] && ok "the status shows the new gains $gains" || bad "gains after reload: $gains"

step "4. systemctl reload (rejected) and journalctl -p err"
ct cp /etc/regenctl/regenctl-bench.yaml /etc/regenctl/good.yaml
ct sed -i 's/^  gains: .*/  gains: [1.0, 2.0, 3.0]/' /etc/regenctl/regenctl-bench.yaml
if ct systemctl reload $UNIT 2>"$BASE/reload.err"; then
    bad "systemctl reload of a rejected file exited 0"
else
    ok "systemctl reload exit $? for the rejected file: $(head -1 "$BASE/reload.err")"
fi
ct cp /etc/regenctl/good.yaml /etc/regenctl/regenctl-bench.yaml
errs=$(ct journalctl -u $UNIT -p err -o cat --no-pager)
echo "$errs" | grep -q reload_rejected && ok "journalctl -p err -u $UNIT lists it:" || bad "no reload_rejected at err"
echo "$errs" | grep reload_rejected | tail -1 | cut -c1-160 | sed 's/^/      /'
ident=$(ct journalctl -u $UNIT -o json -n 30 | jq -r .SYSLOG_IDENTIFIER | sort | uniq -c | xargs)
echo "$ident" | grep -q "regenctl" && ! echo "$ident" | grep -q " env" \
    && ok "identifiers of the last 30 entries: $ident" || bad "identifiers: $ident"
n=$(ct journalctl -u $UNIT EVENT=ready -o cat | wc -l)
[ "$n" -ge 1 ] && ok "fields are searchable: journalctl -u $UNIT EVENT=ready -> $n entry" || bad "EVENT=ready found nothing"
nonjson=$(ct journalctl -u $UNIT _PID="$(prop $UNIT MainPID)" -o cat | grep -vc '^{' || true)
[ "$nonjson" = 0 ] && ok "every line of the running daemon is a JSON object" || bad "$nonjson lines not JSON"

step "5. watchdog: kill -STOP, restart, the failed run's rows kept"
pid=$(prop $UNIT MainPID); restarts=$(prop $UNIT NRestarts)
[ "${pid:-0}" -gt 1 ] || { bad "no main process to stop"; pid=""; }
[ -n "$pid" ] && ct kill -STOP "$pid"
stopped_rows=$(rows)
for _ in $(seq 600); do
    [ -z "$pid" ] && break
    [ "$(prop $UNIT NRestarts)" -gt "$restarts" ] && [ "$(prop $UNIT ActiveState)" = active ] && break
    sleep 0.1
done
if [ "$(prop $UNIT NRestarts)" -gt "$restarts" ]; then
    ok "restarted: pid $pid -> $(prop $UNIT MainPID), NRestarts $(prop $UNIT NRestarts)"
    ct journalctl -u $UNIT -o cat --no-pager | grep -m1 -i "watchdog timeout" | sed 's/^/      /'
else
    bad "no restart after kill -STOP"
fi
after=$(rows)
ct sh -c 'wc -l /var/lib/regenctl/telemetry/*' | sed 's/^/      /'
kept=$(ct sh -c "grep -c '^[0-9]' /var/lib/regenctl/telemetry/bench.1.csv 2>/dev/null" || true)
if [ "${kept:-0}" = "$stopped_rows" ]; then
    ok "the failed run's $stopped_rows rows are all in bench.1.csv, rotated aside at the restart"
else
    bad "the failed run had $stopped_rows rows when stopped; bench.1.csv holds ${kept:-none}"
fi
if [ "$after" -ge "$stopped_rows" ]; then
    ok "rows on disk: $stopped_rows when stopped, $after after the restart (none lost)"
else
    bad "rows on disk: $stopped_rows when stopped, $after after the restart: the failed run lost $((stopped_rows - after))"
fi

step "6. systemctl stop: under 2 s, rheostat parked"
t0=$(date +%s.%N); ct systemctl stop $UNIT; t1=$(date +%s.%N)
dt=$(echo "$t1 - $t0" | bc)
[ "$(echo "$dt < 2" | bc)" = 1 ] && ok "stopped in $dt s, result $(prop $UNIT Result)" || bad "stop took $dt s"
park=$(ct journalctl -u $UNIT EVENT=rheostat_parked -o cat -n 1)
echo "$park" | jq -e '.reached == true' > /dev/null && ok "rheostat parked: $(echo "$park" | jq -c '{target_deg, measured_deg, reached}')" || bad "parked: $park"

step "7. a bad config does not restart in a loop"
ct cp /etc/regenctl/regenctl-bench.yaml /etc/regenctl/good.yaml
ct sh -c 'printf "control:\n  gains: [1.0, 2.0, 3.0]\n" > /etc/regenctl/regenctl-bench.yaml'
ct systemctl reset-failed $UNIT 2>/dev/null
ct systemctl start $UNIT 2>/dev/null
for _ in $(seq 100); do [ "$(prop $UNIT ActiveState)" = failed ] && break; sleep 0.1; done
code=$(prop $UNIT ExecMainStatus)
sleep 4  # a restart loop (RestartSec=1) would show here
r=$(prop $UNIT NRestarts)
if [ "$(prop $UNIT ActiveState)" = failed ] && [ "$r" = 0 ] && [ "$code" = 78 ]; then
    ok "exit status $code, state failed, NRestarts $r after 4 s"
else
    bad "exit status $code, state $(prop $UNIT ActiveState), NRestarts $r"
fi
ct journalctl -u $UNIT -p err SYSLOG_IDENTIFIER=regenctl -o cat -n 1 --no-pager | cut -c1-160 | sed 's/^/      /'
ct cp /etc/regenctl/good.yaml /etc/regenctl/regenctl-bench.yaml

step "8. the vehicle unit waits for can0"
# Where udev runs, Wants=/After= sys-subsystem-net-devices-can0.device hold the start job until
# can0 appears. In a container systemd has no device units (no udev), so what shows here is the
# daemon's own wait: waiting_for_device in the journal and the status, and a stop ends it at once.
ct systemctl start --no-block regenctl
for _ in $(seq 600); do
    ct journalctl -u regenctl EVENT=waiting_for_device -o cat -n 1 2>/dev/null | grep -q can0 && break
    sleep 0.1
done
ct systemctl list-jobs --no-pager | grep -E "can0|regenctl" | sed 's/^/      /'
w=$(ct journalctl -u regenctl EVENT=waiting_for_device -o cat -n 1)
if echo "$w" | grep -q can0; then
    ok "the daemon waits for can0: $(echo "$w" | jq -c '{device, attempts, next_try_s}')"
    echo "$w" | jq -r .error | cut -c1-150 | sed 's/^/      /'
    st=$(ct sudo -u regenctl regenctl status --json | jq -c '{mode, waiting_for: .waiting_for.error}')
    echo "$st" | grep -q waiting_for_device && ok "status: $(echo "$st" | cut -c1-150)" || bad "status: $st"
    t0=$(date +%s.%N); ct systemctl stop regenctl; t1=$(date +%s.%N)
    ok "stopped while waiting in $(echo "$t1 - $t0" | bc) s, result $(prop regenctl Result), exit status $(prop regenctl ExecMainStatus)"
else
    bad "no wait for can0: $(ct journalctl -u regenctl -o cat -n 5)"
    ct systemctl stop regenctl 2>/dev/null
fi

echo
[ "$FAILED" = 0 ] && echo "all checks passed" || echo "SOME CHECKS FAILED"
exit "$FAILED"
