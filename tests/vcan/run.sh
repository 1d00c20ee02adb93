#!/usr/bin/env bash
# Run the real-SocketCAN tests (tests/vcan) inside a user-mode Linux kernel that has vcan.
#
# Usage:
#   tests/vcan/run.sh [PYTEST ARGS...]     # pytest tests/vcan inside the guest (e.g. -q, -k smoke)
#   tests/vcan/run.sh --cmd 'COMMAND'      # any bash command inside the guest instead of pytest
#   tests/vcan/run.sh --systemd            # systemd as PID 1: the units' chain on a real can0
#
# The guest boots from the host's root (read-only hostfs), loads the CAN modules, creates vcan0 and
# runs the job with the project's venv python, HOME=/tmp/home and TMPDIR=/tmp (tmpfs), cwd = repo.
# Prints the guest's console and exits with the job's exit status; a kernel that cannot be fetched
# or booted, or a job that leaves no status, exits non-zero (never a skip).
#
# --systemd boots uml-systemd-init.sh instead: a writable overlay over the read-only root with the
# repo's units and networkd files installed (tests/vcan/systemd/stage.sh), then systemd as PID 1
# running itire-chain.target, whose check service (tests/vcan/systemd/chain-check.sh) writes the
# status and powers off. See tests/vcan/README.md.
#
# Environment:
#   ITIRE_UML_DIR       where the kernel is cached (default: <repo>/.cache/uml)
#   ITIRE_UML_MEM       guest memory (default 1024M)
#   ITIRE_UML_TIMEOUT   seconds before the guest is killed (default 1500; --systemd: 600)
#   ITIRE_UML_VERBOSE=1 show the kernel's boot messages
#   ITIRE_UML_EXTRA_PATHS  colon-separated host paths under /tmp or /run the guest must see (read-only)
#   ITIRE_UML_KEEP=1    keep the results dir (job.sh, console.log, status) after the run
#   ITIRE_VENV          venv to use (default: <repo>/.venv, created by scripts/setup-env)
#   CI, ITIRE_*, CAN_*  forwarded into the guest's environment
set -euo pipefail

die() { echo "vcan/run.sh: ERROR: $*" >&2; exit 1; }

HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
REPO=$(cd "$HERE/../.." && pwd)

mode=pytest
cmd=""
if [[ ${1:-} == --cmd ]]; then
    [[ $# -eq 2 ]] || die "usage: $0 --cmd 'COMMAND'"
    mode=cmd
    cmd=$2
    shift 2
elif [[ ${1:-} == --systemd ]]; then
    [[ $# -eq 1 ]] || die "usage: $0 --systemd"
    mode=systemd
    shift
fi

UML_DIR=${ITIRE_UML_DIR:-$REPO/.cache/uml}
bash "$HERE/fetch-uml.sh" "$UML_DIR" || die "could not fetch the user-mode Linux kernel (see above)"
UML_DIR=$(cd "$UML_DIR" && pwd)
UML=$UML_DIR/usr/bin/linux.uml
MODULES=$(find "$UML_DIR/usr/lib/uml/modules" -mindepth 1 -maxdepth 1 -type d | head -n1)
[[ -x $UML && -n $MODULES ]] || die "no linux.uml or modules under $UML_DIR"

VENV=${ITIRE_VENV:-$REPO/.venv}
if [[ ! -x $VENV/bin/python ]]; then
    bash "$REPO/scripts/setup-env" || die "scripts/setup-env failed"
fi
PY=$VENV/bin/python
[[ -x $PY ]] || die "no python at $PY"

RESULTS=$(mktemp -d "${TMPDIR:-/tmp}/itire-uml.XXXXXX")
RESULTS=$(cd "$RESULTS" && pwd -P)
for p in "$REPO" "$UML_DIR" "$RESULTS" "$PY"; do
    [[ $p != *[[:space:]]* ]] || die "paths with spaces are not supported on the kernel command line: '$p'"
done
# Host paths the guest must see even if they sit under /tmp or /run (which it mounts tmpfs over).
PYBASE=$("$PY" -c 'import sys; print(sys.base_prefix)')
EXPOSE="$REPO:$UML_DIR:$VENV:$PYBASE${ITIRE_UML_EXTRA_PATHS:+:$ITIRE_UML_EXTRA_PATHS}"
[[ $EXPOSE != *[[:space:]]* ]] || die "paths with spaces are not supported on the kernel command line: '$EXPOSE'"
keep_results=${ITIRE_UML_KEEP:-0}
cleanup() { [[ $keep_results == 1 ]] || rm -rf "$RESULTS"; }
trap cleanup EXIT

init=$HERE/uml-init.sh
extra_cmdline=()
if [[ $mode == systemd ]]; then
    init=$HERE/uml-systemd-init.sh
    # fstab=no: the host's /etc/fstab (its disks) means nothing in the guest; the generators read it
    # from the kernel command line, not from systemd's argv.
    extra_cmdline=(fstab=no)
    bash "$HERE/systemd/stage.sh" "$RESULTS" "$REPO" "$VENV" || die "tests/vcan/systemd/stage.sh failed"
fi

# The job the guest runs (bash, cwd = repo). Forward CI/ITIRE_*/CAN_* variables.
{
    echo "# written by tests/vcan/run.sh"
    for name in $(compgen -e); do
        case $name in
        CI | ITIRE_* | CAN_*) [[ $name == ITIRE_UML_* ]] || printf 'export %s=%q\n' "$name" "${!name}" ;;
        esac
    done
    printf 'export PATH=%q:$PATH VIRTUAL_ENV=%q\n' "$VENV/bin" "$VENV"
    # The guest console is a tty: no colour codes unless the host's stdout is a terminal too.
    [[ -t 1 ]] || printf 'export PY_COLORS=%q\n' "${PY_COLORS:-0}"
    printf 'cd %q || exit 97\n' "$REPO"
    if [[ $mode == cmd ]]; then
        printf '%s\n' "$cmd"
    elif [[ $mode == systemd ]]; then
        echo "# unused: --systemd runs itire-chain-check.service (tests/vcan/systemd/chain-check.sh)"
    else
        # pyproject's norecursedirs keeps tests/vcan out of the host run; name it explicitly here.
        # Inside the guest, norecursedirs reverts to pytest's defaults (tests/vcan is named explicitly;
        # pyproject's value, which replaces the defaults, makes hypothesis warn about .hypothesis).
        printf 'exec %q -m pytest -p no:cacheprovider -o %q' "$PY" 'norecursedirs=.* *.egg _darcs build CVS dist node_modules venv {arch}'
        printf ' %q' tests/vcan "$@"
        echo
    fi
} >"$RESULTS/job.sh"

# UML backs the guest's memory with a file in $TMPDIR, else /dev/shm. A small /dev/shm (containers
# often have 64 MB) would crash the guest: then use a directory on disk instead.
MEM=${ITIRE_UML_MEM:-1024M}
[[ $MEM =~ ^([0-9]+)([MG])$ ]] || die "ITIRE_UML_MEM must look like 1024M or 2G, got '$MEM'"
mem_mb=${BASH_REMATCH[1]}
[[ ${BASH_REMATCH[2]} == G ]] && mem_mb=$((mem_mb * 1024))
uml_env=()
if [[ -z ${TMPDIR:-} ]]; then
    shm_free_mb=$(df -Pm /dev/shm 2>/dev/null | awk 'NR == 2 { print $4 }')
    if [[ -z $shm_free_mb ]] || ((shm_free_mb < mem_mb + 64)); then
        echo "vcan/run.sh: /dev/shm has ${shm_free_mb:-no} MB free; guest memory goes to $RESULTS/uml"
        uml_env=(TMPDIR="$RESULTS/uml")
    fi
fi

quiet=quiet
[[ ${ITIRE_UML_VERBOSE:-0} == 1 ]] && quiet=""
mkdir -p "$RESULTS/uml"
timeout_s=${ITIRE_UML_TIMEOUT:-1500}
[[ $mode == systemd ]] && timeout_s=${ITIRE_UML_TIMEOUT:-600}
echo "vcan/run.sh: booting $("$UML" --version 2>&1 | head -n1)um (mem=$MEM), job: $(tail -n1 "$RESULTS/job.sh")"
start=$(date +%s.%N)
set +e
env "${uml_env[@]}" timeout --kill-after=10 "$timeout_s" "$UML" \
    mem="$MEM" seccomp=on rootfstype=hostfs rootflags=/ ro \
    init="$init" con0=fd:0,fd:1 con=null ubd0=/dev/null \
    umid="itire-$$" uml_dir="$RESULTS/uml" $quiet \
    ITIRE_UML_RESULTS="$RESULTS" ITIRE_UML_MODULES="$MODULES" ITIRE_UML_EXPOSE="$EXPOSE" "${extra_cmdline[@]}" \
    </dev/null 2>&1 | tr -d '\r' | tee "$RESULTS/console.log"
uml_rc=${PIPESTATUS[0]}
set -e
elapsed=$(awk -v s="$start" -v e="$(date +%s.%N)" 'BEGIN { printf "%.1f", e - s }')

if [[ ! -f $RESULTS/status ]]; then
    keep_results=1
    reason="the guest wrote no exit status"
    [[ -f $RESULTS/booted ]] || reason="the guest did not boot to its init script"
    [[ -f $RESULTS/init-error ]] && reason="guest init failed: $(cat "$RESULTS/init-error")"
    ((uml_rc == 124 || uml_rc == 137)) && reason="$reason (killed after ${timeout_s} s)"
    die "$reason; linux.uml exit code $uml_rc after ${elapsed} s; console log kept in $RESULTS/console.log"
fi
status=$(cat "$RESULTS/status")
[[ $status =~ ^[0-9]+$ ]] || die "bad status file content: '$status'"
echo "vcan/run.sh: guest job exited with status $status (boot + job ${elapsed} s)"
exit "$status"
