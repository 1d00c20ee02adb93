"""The systemd units: ``systemd-analyze verify`` and ``security``, and the logger really started by systemd.

The unit files ship with ``ExecStart=/opt/itire/venv/bin/itire`` (the install path of
``systemd/README.md``); verify checks that the binary exists, so the tests verify a copy whose
``ExecStart`` points at this checkout's ``itire`` (the only textual change).

The real start boots systemd in a ``systemd-nspawn --volatile=yes -D /`` container (root needed)
and installs the logger unit in it. What differs from production, and why:

* the ``BindsTo=``/``After=`` on ``sys-subsystem-net-devices-can0.device`` are deleted from the
  installed copy: there is no udev (so no device units) in a container, and systemd does not
  allow resetting dependencies from a drop-in;
* a drop-in replaces ``ExecStart`` (python ``-m itire run`` with ``--simulate drive-demo`` on a
  ``virtual`` bus, so no CAN device is needed) and sets ``PYTHONPATH``; the interpreter, the
  site-packages and the checkout are bind-mounted read-only under ``/opt/itire`` (so a
  checkout under /tmp, hidden by ``PrivateTmp=yes``, or an interpreter under /root, hidden by
  ``ProtectHome=yes`` and unreadable for the ``DynamicUser``, still works);
* everything else (Type=notify, DynamicUser, ProtectSystem=strict, StateDirectory, the syscall
  filter, MemoryDenyWriteExecute, ...) is the shipped unit.
"""

from __future__ import annotations

import configparser
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import sysconfig
import time
import uuid
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
UNITS = REPO / "systemd"
SERVICES = ("itire-logger.service", "itire-simulator.service")
INSTALL_ITIRE = "/opt/itire/venv/bin/itire"
GOOD_LEVELS = ("PERFECT", "SAFE", "OK")

needs_analyze = pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze missing")


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def local_copy(tmp_path: Path, name: str) -> Path:
    itire = Path(sys.executable).with_name("itire")
    assert itire.is_file(), itire
    text = (UNITS / name).read_text()
    assert INSTALL_ITIRE in text
    out = tmp_path / name
    out.write_text(text.replace(INSTALL_ITIRE, str(itire)))
    return out


@needs_analyze
@pytest.mark.parametrize("name", SERVICES)
def test_systemd_analyze_verify_is_clean(tmp_path, name):
    unit = local_copy(tmp_path, name)
    r = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert name not in r.stderr, r.stderr  # no warning about this unit either


def exposure(tmp_path: Path, name: str) -> tuple[float, str]:
    unit = local_copy(tmp_path, name)
    r = subprocess.run(
        ["systemd-analyze", "security", "--offline=yes", str(unit)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    m = re.search(r"Overall exposure level for \S+: ([0-9.]+) (\w+)", r.stdout)
    assert m, r.stdout[-500:]
    return float(m.group(1)), m.group(2)


@needs_analyze
@pytest.mark.parametrize("name", SERVICES)
def test_systemd_analyze_security_is_ok_or_better(tmp_path, name):
    score, level = exposure(tmp_path, name)
    assert level in GOOD_LEVELS, (score, level)
    assert score <= 2.5, score  # "OK" band (hardened Type=notify unit measured at 1.4)


def test_networkd_files():
    cfg = configparser.ConfigParser(strict=True, interpolation=None)
    cfg.optionxform = str
    cfg.read(UNITS / "80-can0.network")
    assert cfg["Match"]["Name"] == "can0"
    assert cfg["CAN"]["BitRate"] == "1M" and cfg["CAN"]["RestartSec"] == "100ms"
    nd = configparser.ConfigParser(strict=True, interpolation=None)
    nd.optionxform = str
    nd.read(UNITS / "80-vcan0.netdev")
    assert dict(nd["NetDev"]) == {"Name": "vcan0", "Kind": "vcan"}
    nw = configparser.ConfigParser(strict=True, interpolation=None)
    nw.optionxform = str
    nw.read(UNITS / "80-vcan0.network")
    assert nw["Match"]["Name"] == "vcan0"


def test_logger_unit_essentials():
    cfg = configparser.ConfigParser(strict=False, interpolation=None)
    cfg.optionxform = str
    cfg.read(UNITS / "itire-logger.service")
    s, u = cfg["Service"], cfg["Unit"]
    assert s["Type"] == "notify" and s["Restart"] == "on-failure" and s["WatchdogSec"]
    assert s["DynamicUser"] == "yes" and s["ProtectSystem"] == "strict" and s["StateDirectory"] == "itire"
    assert u["BindsTo"] == "sys-subsystem-net-devices-can0.device"
    assert "sys-subsystem-net-devices-can0.device" in u["After"]
    assert "AF_CAN" in s["RestrictAddressFamilies"]


# --------------------------------------------------------------------------- systemd-nspawn
def run(cmd, timeout=60, check=True, **kw) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)
    if check and r.returncode != 0:
        raise AssertionError(f"{cmd}: rc {r.returncode}\n{r.stdout}\n{r.stderr}")
    return r


class Container:
    """A systemd container booted from the host's root (volatile), torn down on close."""

    def __init__(self, binds: dict[str, str], log: Path) -> None:
        cmd = ["systemd-nspawn", "--register=no", "--keep-unit", "--volatile=yes", "-D", "/", "-b",
               f"--uuid={uuid.uuid4()}", "--console=pipe"]  # fmt: skip
        cmd += [f"--bind-ro={src}:{dst}" for src, dst in binds.items()]
        cmd += ["systemd.firstboot=off"]
        self.log = open(log, "w")  # noqa: SIM115 (closed in close())
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=self.log, stderr=subprocess.STDOUT)
        self.leader = self._find_leader(time.monotonic() + 30)

    def _find_leader(self, deadline: float) -> int:
        p = self.proc.pid
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"systemd-nspawn exited {self.proc.returncode}")
            try:
                kids = Path(f"/proc/{p}/task/{p}/children").read_text().split()
            except OSError:
                kids = []
            if kids:
                return int(kids[0])
            time.sleep(0.05)  # polling /proc
        raise AssertionError("no container leader process")

    def sh(self, *cmd: str, timeout: float = 60, check: bool = True, input: str | None = None):
        return run(["nsenter", "-t", str(self.leader), "-a", *cmd], timeout=timeout, check=check, input=input)

    def wait_booted(self, deadline: float) -> str:
        state = ""
        while time.monotonic() < deadline:
            state = self.sh("systemctl", "is-system-running", check=False, timeout=20).stdout.strip()
            if state in ("running", "degraded"):
                return state
            time.sleep(0.2)  # polling systemd's state
        raise AssertionError(f"container never booted (state {state!r})")

    def write(self, path: str, text: str) -> None:
        self.sh("sh", "-c", f"mkdir -p {os.path.dirname(path)} && cat > {path}", input=text)

    def show(self, unit: str, *props: str) -> dict[str, str]:
        out = self.sh("systemctl", "show", "-p", ",".join(props), unit).stdout
        return dict(line.split("=", 1) for line in out.splitlines() if "=" in line)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)  # nspawn: orderly poweroff of the container
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self.log.close()


def poll(fn, deadline: float, what: str, interval: float = 0.25):
    last = None
    while time.monotonic() < deadline:
        last = fn()
        if last:
            return last
        time.sleep(interval)  # polling observable state against a deadline
    raise AssertionError(f"timed out waiting for {what} (last {last!r})")


QUERY = """
import json, sqlite3, sys
try:
    con = sqlite3.connect(sys.argv[1], timeout=5)
    print(json.dumps(con.execute(sys.argv[2]).fetchall()))
except sqlite3.Error as exc:
    print(json.dumps(None))
"""


def db_rows(c: Container, python: str, db: str, sql: str):
    """Rows of ``sql`` on the container's database (queried inside it), None while it does not exist."""
    r = c.sh("sh", "-c", f'test -f {db} && exec {python} -c "$0" {db} "$1"', QUERY, sql, check=False)
    if r.returncode != 0 or not r.stdout.strip():
        return None
    rows = json.loads(r.stdout)
    return None if rows is None else [tuple(x) for x in rows]


CONTAINER_CONFIG = """
bus: {interface: virtual, channel: itire-nspawn}
wheels:
  - {name: w1, node: 0}
storage: {flush_interval_s: 0.1}
"""


@pytest.mark.slow
def test_logger_unit_under_systemd_ready_and_watchdog_restart(tmp_path):
    missing = [t for t in ("systemd-nspawn", "nsenter") if shutil.which(t) is None]
    if os.geteuid() != 0 or missing:
        reason = f"needs root and {', '.join(missing) or 'systemd-nspawn'}"
        if in_ci():
            pytest.fail(f"CI must run the systemd-nspawn test: {reason}")
        pytest.skip(reason)
    etc = tmp_path / "etc-itire"
    etc.mkdir()
    (etc / "itire.yaml").write_text(CONTAINER_CONFIG)
    os.chmod(etc, 0o755)  # the DynamicUser reads it (tmp_path is 0700)
    os.chmod(etc / "itire.yaml", 0o644)
    pyver = f"python{sys.version_info.major}.{sys.version_info.minor}"
    # the installed layout of the checkout (itire.* with the root's layer folders as subpackages,
    # as pyproject's package-dir maps them): symlinks into the checkout bound at /opt/itire/src
    pkg = tmp_path / "pkg"
    (pkg / "itire").mkdir(parents=True)
    for entry in (REPO / "itire").iterdir():
        (pkg / "itire" / entry.name).symlink_to(f"/opt/itire/src/itire/{entry.name}")
    for layer in ("daq", "estimator", "storage", "simulator"):
        (pkg / "itire" / layer).symlink_to(f"/opt/itire/src/{layer}")
    for d in (tmp_path, pkg, pkg / "itire"):
        os.chmod(d, 0o755)
    binds = {
        sys.base_prefix: "/opt/itire/python",
        sysconfig.get_paths()["purelib"]: "/opt/itire/site",
        str(REPO): "/opt/itire/src",
        str(pkg): "/opt/itire/pkg",
        str(etc): "/etc/itire",
    }
    unit = re.sub(r"(?m)^(BindsTo|After)=sys-subsystem-net-devices-can0\.device.*\n", "",
                  (UNITS / "itire-logger.service").read_text())  # fmt: skip
    assert "can0.device" not in unit
    dropin = (
        "[Service]\nExecStart=\n"
        f"ExecStart=/opt/itire/python/bin/{pyver} -m itire run --config /etc/itire/itire.yaml "
        "--db %S/itire/itire.db --simulate drive-demo\n"
        "Environment=PYTHONPATH=/opt/itire/site:/opt/itire/pkg\n"
        # the interpreter's libpython lives under the bound base prefix (its rpath is under /root,
        # hidden by ProtectHome=yes; without this the loader finds Debian's older libpython3.11)
        "Environment=LD_LIBRARY_PATH=/opt/itire/python/lib\n"
        "WatchdogSec=4\n"
    )
    c = Container(binds, tmp_path / "console.log")
    try:
        c.wait_booted(time.monotonic() + 60)
        c.write("/etc/systemd/system/itire-logger.service", unit)
        c.write("/etc/systemd/system/itire-logger.service.d/50-test.conf", dropin)
        c.sh("systemctl", "daemon-reload")
        # Type=notify: `systemctl start` returns once the service sent READY=1
        c.sh("systemctl", "start", "itire-logger.service", timeout=120)
        st = c.show("itire-logger.service", "ActiveState", "SubState", "StatusText", "NRestarts", "User")
        assert (st["ActiveState"], st["SubState"], st["NRestarts"]) == ("active", "running", "0"), st
        # READY=1 carries "logging session 1 from ..."; the periodic STATUS= ("session 1: ...") follows
        assert st["StatusText"].startswith(("logging session 1 ", "session 1")), st
        poll(lambda: c.show("itire-logger.service", "StatusText")["StatusText"].startswith("session 1"),
             time.monotonic() + 30, "the periodic STATUS= of session 1")  # fmt: skip
        db = "/var/lib/private/itire/itire.db"  # the DynamicUser's state directory
        py = f"/opt/itire/python/bin/{pyver}"
        fused = "SELECT COUNT(*) FROM revolutions WHERE channel='fused'"
        poll(lambda: (db_rows(c, py, db, fused) or [(0,)])[0][0] > 3,
             time.monotonic() + 60, "fused revolutions in the state directory's database")  # fmt: skip
        owner = c.sh("stat", "-c", "%u", db).stdout.strip()
        assert owner != "0"  # written by the dynamic user, not root

        # the watchdog: the main loop stops pinging 2 s after READY; systemd kills and restarts it
        hang = "[Service]\nEnvironment=ITIRE_FAULT=hang@2\n"
        c.write("/etc/systemd/system/itire-logger.service.d/60-hang.conf", hang)
        c.sh("systemctl", "daemon-reload")
        c.sh("systemctl", "restart", "itire-logger.service", timeout=120)
        poll(lambda: int(c.show("itire-logger.service", "NRestarts")["NRestarts"]) >= 1,
             time.monotonic() + 90, "NRestarts >= 1")  # fmt: skip
        journal = c.sh("journalctl", "-u", "itire-logger.service", "--no-pager").stdout
        assert "Watchdog timeout" in journal and "Failed with result 'watchdog'" in journal, journal[-2000:]
        assert "event=fault_injected fault=hang" in journal
        # after the restart: READY again, a new session, the killed one marked aborted
        poll(lambda: (db_rows(c, py, db, "SELECT COUNT(*) FROM sessions") or [(0,)])[0][0] >= 3,
             time.monotonic() + 90, "a third session after the watchdog restart")  # fmt: skip
        sessions = db_rows(c, py, db, "SELECT id, status FROM sessions ORDER BY id")
        assert sessions[:2] == [(1, "closed"), (2, "aborted")], sessions
        assert db_rows(c, py, db, "PRAGMA integrity_check") == [("ok",)]
    finally:
        c.close()
