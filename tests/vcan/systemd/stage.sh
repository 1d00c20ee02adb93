#!/usr/bin/env bash
# Stage the files the UML systemd chain installs into the guest's writable root (used by
# tests/vcan/run.sh --systemd; not run by hand).
#
# Usage: stage.sh RESULTS REPO VENV
# Writes RESULTS/overlay, a tree that uml-systemd-init.sh copies over the guest's (overlay) root,
# and RESULTS/mounts, "HOST_PATH GUEST_PATH" lines it mounts read-only (hostfs).
#
# Installs the repo's units and networkd files unchanged (systemd/), the test-only networkd
# files, target, check service and drop-ins (tests/vcan/systemd/), /etc/itire/itire.yaml, and
# /opt/itire/venv: a venv whose interpreter, site-packages and checkout are the project's
# (mounted under /opt/itire, so that ProtectHome=yes and PrivateTmp=yes, which hide /root, /home
# and /tmp from the units, cannot hide a checkout or an interpreter living there).
set -euo pipefail
die() { echo "systemd/stage.sh: ERROR: $*" >&2; exit 1; }
[[ $# -eq 3 ]] || die "usage: $0 RESULTS REPO VENV"
RESULTS=$1 REPO=$2 VENV=$3
DEST=$RESULTS/overlay MOUNTS=$RESULTS/mounts
HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
PY=$VENV/bin/python

pyver=$("$PY" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')
pyfull=$("$PY" -c 'import platform; print(platform.python_version())')
pybase=$(cd "$("$PY" -c 'import sys; print(sys.base_prefix)')" && pwd -P)
site=$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
pyreal=$(readlink -f "$PY")
[[ $pyreal == "$pybase"/* ]] || die "the venv's interpreter $pyreal is not under its base prefix $pybase"
pyrel=${pyreal#"$pybase"/}
[[ -d $site ]] || die "no site-packages at $site"

install -d -m 0755 "$DEST"/etc/systemd/system "$DEST"/etc/systemd/network "$DEST"/etc/itire \
    "$DEST"/usr/local/libexec "$DEST"/opt/itire/python "$DEST"/opt/itire/src \
    "$DEST"/opt/itire/venv/bin "$DEST/opt/itire/venv/lib/python$pyver/site-packages"
# The repo's units and networkd files, unchanged.
install -m 0644 "$REPO"/systemd/itire-logger.service "$REPO"/systemd/itire-simulator.service \
    "$DEST"/etc/systemd/system/
install -m 0644 "$REPO"/systemd/80-vcan0.netdev "$REPO"/systemd/80-vcan0.network "$DEST"/etc/systemd/network/
# Test-only files.
install -m 0644 "$HERE"/70-can0-vcan.netdev "$HERE"/70-can0-vcan.network "$DEST"/etc/systemd/network/
install -m 0644 "$HERE"/itire-chain.target "$HERE"/itire-chain-check.service "$DEST"/etc/systemd/system/
install -m 0644 "$HERE"/itire.yaml "$HERE"/chain-scenario.yaml "$DEST"/etc/itire/
install -m 0755 "$HERE"/chain-check.sh "$DEST"/usr/local/libexec/itire-chain-check
install -d -m 0755 "$DEST"/etc/systemd/system/itire-simulator.service.d \
    "$DEST"/etc/systemd/system/itire-logger.service.d
install -m 0644 "$HERE"/itire-simulator.service.d/50-uml-scenario.conf \
    "$DEST"/etc/systemd/system/itire-simulator.service.d/
install -m 0644 "$HERE"/itire-logger.service.d/50-uml-start-timeout.conf \
    "$DEST"/etc/systemd/system/itire-logger.service.d/

# /opt/itire/venv: pyvenv.cfg names the interpreter mounted at /opt/itire/python; its
# site-packages is the project venv's; the console script is the project's with its #! line
# pointing at /opt/itire/venv/bin/python3.
printf 'home = /opt/itire/python/%s\ninclude-system-site-packages = false\nversion = %s\n' \
    "$(dirname "$pyrel")" "$pyfull" >"$DEST"/opt/itire/venv/pyvenv.cfg
ln -s "/opt/itire/python/$pyrel" "$DEST"/opt/itire/venv/bin/python3
ln -s python3 "$DEST"/opt/itire/venv/bin/python
[[ -f $VENV/bin/itire ]] || die "no console script $VENV/bin/itire"
{
    echo '#!/opt/itire/venv/bin/python3'
    tail -n +2 "$VENV"/bin/itire
} >"$DEST"/opt/itire/venv/bin/itire
chmod 0755 "$DEST"/opt/itire/venv/bin/itire
{
    echo "$pybase /opt/itire/python"
    echo "$site /opt/itire/venv/lib/python$pyver/site-packages"
    echo "$REPO /opt/itire/src"
} >"$MOUNTS"

# /opt/itire/pkg/itire: the installed layout of the checkout (one package, itire.*, with the
# layer folders of the repository root as its subpackages, as pyproject's package-dir maps them),
# as symlinks into the checkout mounted at /opt/itire/src.
install -d -m 0755 "$DEST"/opt/itire/pkg/itire
for entry in "$REPO"/itire/*; do
    ln -s "/opt/itire/src/itire/$(basename "$entry")" "$DEST/opt/itire/pkg/itire/"
done
for layer in daq estimator storage simulator; do
    ln -s "/opt/itire/src/$layer" "$DEST/opt/itire/pkg/itire/$layer"
done

# The environment both units need for that venv: that view first on sys.path (the editable
# install's finder may point at a path the sandbox hides) and, for an interpreter whose RUNPATH
# names its own lib directory (pyenv under /root, hidden by ProtectHome=yes), that directory at
# its /opt/itire path; otherwise the loader would pick Debian's libpython.
env="PYTHONPATH=/opt/itire/pkg"
libpython=$(ldd "$pyreal" | awk '/libpython/ { print $3; exit }')
if [[ -n $libpython && $libpython == "$pybase"/* ]]; then
    env="$env LD_LIBRARY_PATH=/opt/itire/python/$(dirname "${libpython#"$pybase"/}")"
fi
for unit in itire-logger itire-simulator; do
    printf '%s\n' "# TEST ONLY (written by tests/vcan/systemd/stage.sh): run the checkout mounted at /opt/itire/src" \
        "[Service]" "Environment=$env" >"$DEST/etc/systemd/system/$unit.service.d/40-uml-paths.conf"
done
echo "ITIRE_UML_RESULTS=$RESULTS" >"$DEST"/etc/itire-chain.env
echo "systemd/stage.sh: python $pyfull ($pyreal), $env"
