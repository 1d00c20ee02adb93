#!/bin/bash
# The UML systemd chain check (installed as /usr/local/libexec/itire-chain-check and run by
# itire-chain-check.service with systemd as PID 1; see tests/vcan/README.md):
#   systemd-networkd creates can0 (vcan) and vcan0 -> sys-subsystem-net-devices-can0.device active
#   -> itire-logger.service active (Type=notify: READY=1) -> itire-simulator.service sends on can0
#   -> per-revolution rows (r1.circ, r3.circ, fused) in /var/lib/itire/itire.db -> `systemctl stop` closes
#   the session, the unit ends inactive (not failed) -> started again, rows in session 2,
#   `ip link del can0` stops both units through BindsTo= and closes that session too.
# Writes 0 (pass) or 1 (fail) to $ITIRE_UML_RESULTS/status; on failure prints the journals.
# Waits are polls of observable state against a deadline, never fixed sleeps.
set -uo pipefail
R=${ITIRE_UML_RESULTS:?ITIRE_UML_RESULTS not set (EnvironmentFile=/etc/itire-chain.env)}
PY=/opt/itire/venv/bin/python3
DB=/var/lib/itire/itire.db
LOGGER=itire-logger.service
SIM=itire-simulator.service
CAN0_DEV=sys-subsystem-net-devices-can0.device
MIN_ROWS=10 # per channel (r1.circ, r3.circ, fused) in session 1: half of one 20-revolution drive
CHANNELS="r1.circ r3.circ fused"

say() { printf 'chain-check [%6.1f s since boot]: %s\n' "$(cut -d' ' -f1 /proc/uptime)" "$*"; }
finish() {
    # the whole journal for ITIRE_UML_KEEP=1 (run.sh deletes the results directory otherwise)
    journalctl -b --no-pager -o short-monotonic >"$R/journal.txt" 2>&1
    echo "$1" >"$R/status"
    sync
}
dump() {
    local u
    for u in systemd-networkd.service "$LOGGER" "$SIM"; do
        echo "----- journalctl -u $u"
        journalctl -b -u "$u" --no-pager -o short-monotonic | tail -n 100
    done
    echo "----- systemctl status"
    systemctl status --no-pager -l "$LOGGER" "$SIM" "$CAN0_DEV" 2>&1 | tail -n 60
    echo "----- systemctl --failed"
    systemctl --failed --no-pager
    echo "----- $DB"
    ls -la "$(dirname "$(readlink -f "$DB")")"
    for sql in "SELECT id, status, started_s, ended_s, source FROM sessions" \
        "SELECT session_id, channel, COUNT(*) FROM revolutions GROUP BY session_id, channel" \
        "SELECT session_id, COUNT(*), MAX(seq) FROM write_batches GROUP BY session_id"; do
        echo "$sql:"
        q "$sql" 2>&1
    done
    echo "----- networkctl list; ip -details link"
    networkctl list --no-pager
    ip -details link show
}
fail() {
    trap - TERM
    say "FAIL: $*"
    dump
    finish 1
    exit 1
}
trap 'fail "terminated (the check service ran out of time?)"' TERM
# poll SECONDS WHAT COMMAND...: run COMMAND until it succeeds, fail after SECONDS.
poll() {
    local secs=$1 what=$2 end
    shift 2
    end=$((SECONDS + secs))
    until "$@"; do
        ((SECONDS < end)) || fail "timed out after $secs s waiting for $what"
        sleep 0.2 # polling observable state against the deadline above
    done
}
show() { systemctl show -p "$2" --value "$1"; }
# q SQL: rows of SQL on the logger's database ("|"-separated), nothing while it does not exist.
q() {
    [[ -f $DB ]] || return 0
    "$PY" -I -c 'import sqlite3, sys
con = sqlite3.connect(sys.argv[1], timeout=5)
for row in con.execute(sys.argv[2]):
    print("|".join(map(str, row)))' "$DB" "$1"
}
link_up() { ip -details -o link show dev "$1" 2>/dev/null | grep -Eq "<([^>]*,)?UP[,>].* vcan "; }
configured() { [[ $(networkctl list --no-legend --no-pager "$1" 2>/dev/null | awk '{ print $5 }') == configured ]]; }
is_active() { [[ $(systemctl is-active "$1") == active ]]; }
is_inactive() { [[ $(systemctl is-active "$1") == inactive ]]; }
rows_ready() {
    local counts
    counts=$(q "SELECT channel, COUNT(*) FROM revolutions WHERE session_id = 1 GROUP BY channel")
    for ch in $CHANNELS; do
        [[ $(awk -F'|' -v c="$ch" '$1 == c { print $2 }' <<<"$counts") -ge $MIN_ROWS ]] 2>/dev/null || return 1
    done
}
fused_rows() { [[ -n $(q "SELECT 1 FROM revolutions WHERE session_id = $1 AND channel = 'fused' LIMIT 1") ]]; }
# a whole drive sent: "published N of N frames on socketcan:can0 ..." in the simulator's journal
sim_published() { journalctl -b -u "$SIM" --no-pager -o cat | grep -Eq '^published ([0-9]+) of \1 frames on socketcan:can0'; }
session_closed() { [[ $(q "SELECT status, ended_s IS NOT NULL FROM sessions WHERE id = $1") == "closed|1" ]]; }

say "systemd $(systemctl --version | head -n1 | cut -d' ' -f2) is PID 1 ($(cat /proc/1/comm)); starting systemd-networkd"
[[ $(cat /proc/1/comm) == systemd ]] || fail "PID 1 is $(cat /proc/1/comm), not systemd"
systemctl start systemd-networkd.service || fail "systemctl start systemd-networkd.service"

# 1. networkd creates can0 (test .netdev, Kind=vcan) and vcan0 (systemd/80-vcan0.netdev) and brings them up
for dev in can0 vcan0; do
    poll 60 "$dev created (vcan) and up by systemd-networkd" link_up "$dev"
    poll 60 "networkctl: $dev configured" configured "$dev"
done
say "networkd: $(networkctl list --no-legend --no-pager | awk '$2 ~ /can/ { printf "%s %s %s %s; ", $2, $3, $4, $5 }')"
poll 30 "$CAN0_DEV active (udev)" is_active "$CAN0_DEV"
say "$CAN0_DEV: $(systemctl show -p ActiveState -p SysFSPath "$CAN0_DEV" | tr '\n' ' ')"

# 2. the logger: `systemctl start` of a Type=notify unit returns once it sent READY=1
say "systemctl start $LOGGER"
systemctl start "$LOGGER" || fail "systemctl start $LOGGER failed"
st=$(systemctl show -p Type -p ActiveState -p SubState -p NRestarts -p StatusText -p MainPID "$LOGGER")
ready_s=$(awk -v a="$(show "$LOGGER" ActiveEnterTimestampMonotonic)" -v b="$(show "$LOGGER" InactiveExitTimestampMonotonic)" \
    'BEGIN { printf "%.1f", (a - b) / 1e6 }')
say "$LOGGER: $(tr '\n' ' ' <<<"$st")(READY ${ready_s} s after the start)"
has() { grep -qx "$1" <<<"$st"; }
if ! { has Type=notify && has ActiveState=active && has SubState=running && has NRestarts=0; }; then
    fail "$LOGGER is not active/running after READY"
fi
pid=$(show "$LOGGER" MainPID)
say "logger process $pid: user $(ps -o user= -p "$pid"), $(grep -E '^(Uid|NoNewPrivs|Seccomp|CapEff):' "/proc/$pid/status" | tr -s '\t\n' '  ')"

# 3. the simulator (the bench sensor node) sends its drive on can0, over and over
say "systemctl start $SIM"
systemctl start "$SIM" || fail "systemctl start $SIM failed"
is_active "$SIM" || fail "$SIM is not active"

# 4. rows per revolution in the state directory's database
poll 180 ">= $MIN_ROWS revolutions of each of $CHANNELS in $DB" rows_ready
say "rows in session 1: $(q "SELECT channel || ' ' || COUNT(*) || ' (Fz ' || CAST(MIN(fz_n) AS INT) || '..' || CAST(MAX(fz_n) AS INT) || ' N)' FROM revolutions WHERE session_id = 1 GROUP BY channel" | tr '\n' ' ')"
say "database: $(ls -l "$(readlink -f "$DB")")"
ps -o pid=,user=,etime=,args= -p "$(show "$SIM" MainPID)" | sed 's/^/chain-check: simulator: /'

# 5. systemctl stop (SIGTERM during traffic): the session is closed, the unit inactive, not failed
say "systemctl stop $LOGGER"
systemctl stop "$LOGGER" || fail "systemctl stop $LOGGER failed"
st=$(systemctl show -p ActiveState -p Result -p ExecMainCode -p ExecMainStatus "$LOGGER")
say "$LOGGER after stop: $(tr '\n' ' ' <<<"$st")"
if ! { has ActiveState=inactive && has Result=success && has ExecMainStatus=0; }; then
    fail "$LOGGER did not end inactive with result success and exit status 0"
fi
session_closed 1 || fail "session 1 not closed: $(q "SELECT id, status, ended_s FROM sessions")"
say "sessions: $(q "SELECT id, status, ROUND(ended_s - started_s, 1) || ' s', source FROM sessions" | tr '\n' ' ')"

# 6. BindsTo=: with the logger running again (joining the simulator's stream mid-drive) and
# storing rows, deleting can0 stops both units.
systemctl start "$LOGGER" || fail "second systemctl start $LOGGER failed"
poll 120 "fused revolutions in session 2" fused_rows 2
poll 60 "a whole drive published by $SIM" sim_published
say "simulator: $(journalctl -b -u "$SIM" --no-pager -o cat | grep -E '^published' | sort | uniq -c | tr -s ' \n' '  ')restarts $(show "$SIM" NRestarts)"
is_active "$SIM" || fail "$SIM is not active before ip link del can0"
say "ip link del can0 (logger and simulator active)"
ip link del can0 || fail "ip link del can0"
poll 30 "$CAN0_DEV inactive" is_inactive "$CAN0_DEV"
poll 60 "$LOGGER stopped through BindsTo=" is_inactive "$LOGGER"
poll 60 "$SIM stopped through BindsTo=" is_inactive "$SIM"
st=$(systemctl show -p ActiveState -p Result -p ExecMainStatus "$LOGGER")
has Result=success || fail "$LOGGER after can0 vanished: $(tr '\n' ' ' <<<"$st")"
session_closed 2 || fail "session 2 not closed: $(q "SELECT id, status, ended_s FROM sessions")"
say "after ip link del can0: $LOGGER $(tr '\n' ' ' <<<"$st")| $SIM $(systemctl is-active "$SIM") | sessions: $(q "SELECT id, status FROM sessions" | tr '\n' ' ')"
journalctl -b -u "$LOGGER" --no-pager -o cat | grep -E 'event=(ready|stopped)|Stopping|Deactivated|BindsTo|Stopped' | tail -n 12 | sed 's/^/chain-check: logger journal: /'

msgs=$(journalctl -b --no-pager -o cat _PID=1 | grep -iE 'bpf|seccomp|namespace|not supported|unsupported' |
    sort | uniq -c | tr -s ' \n' '  ')
say "systemd (PID 1) messages about sandboxing features: ${msgs:-none}"
say "PASS"
finish 0
