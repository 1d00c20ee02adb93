"""The car's install, exactly as documented: ``bash scripts/install-car VENV`` from a copy of the
checkout's tracked files into a new venv. One top-level package; no matplotlib and no tqdm in the
venv (not installed and then removed: never installed); the logger and the demo run, and the
commands that need the figures say in one line how to get them.

filterpy (a hard dependency: the Kalman smoothing) declares matplotlib as an install requirement
although it imports it only in its plotting helpers, so a plain ``pip install .`` brings
matplotlib in; ``scripts/install-car`` installs filterpy without its declared dependencies (see
the script). Takes 30-90 s (pip's cache, no network)."""

from __future__ import annotations

import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow
TIMEOUT_S = 600.0  # the install under a loaded machine


def _run(cmd, cwd, timeout=TIMEOUT_S, env_extra=None, **kw) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    env.update(env_extra or {})
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, **kw)


@pytest.fixture(scope="module")
def lean(tmp_path_factory):
    """A venv made by ``bash scripts/install-car VENV`` in a copy of the checkout's tracked files."""
    root = tmp_path_factory.mktemp("lean")
    src = root / "src"
    files = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout.split(
        b"\0"
    )
    for name in filter(None, files):
        rel = Path(os.fsdecode(name))
        if (REPO / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / rel, src / rel)
    venv = root / "venv"
    script = str(src / "scripts" / "install-car")
    res = _run(["bash", script, str(venv)], root, env_extra={"ITIRE_PYTHON": sys.executable})
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-3000:]
    assert "no matplotlib" in res.stdout
    return root, venv, venv / "bin" / "python"


def test_one_top_level_package(lean):
    _, venv, py = lean
    site = Path(
        _run(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], venv
        ).stdout.strip()
    )
    (dist,) = site.glob("itire-*.dist-info")
    tops = {line.split(",")[0].split("/")[0] for line in (dist / "RECORD").read_text().splitlines()}
    tops = {t for t in tops if t != ".." and not t.endswith(".dist-info")}  # ../../../bin/itire
    assert tops == {"itire"}
    # the layers import as subpackages of itire from site-packages (not from a checkout)
    res = _run(
        [str(py), "-c", "import itire.storage.db as d, itire.daq.codec as c; print(d.__file__, c.__file__)"],
        venv,
    )
    assert res.returncode == 0, res.stderr
    assert all(Path(f).is_relative_to(site / "itire") for f in res.stdout.split())
    for name in ("daq", "estimator", "storage", "simulator"):
        assert _run([str(py), "-c", f"import {name}"], venv).returncode != 0


def test_matplotlib_and_tqdm_only_through_the_report_extra(lean):
    _, venv, py = lean
    res = _run(
        [str(py), "-c", "import importlib.metadata as m; print('\\n'.join(m.requires('itire')))"], venv
    )
    reqs = res.stdout.splitlines()
    for name in ("matplotlib", "tqdm"):
        mine = [r for r in reqs if r.startswith(name)]
        assert mine and all('extra == "report"' in r for r in mine), mine


def test_the_car_install_has_no_matplotlib_and_a_working_smoother(lean):
    root, venv, py = lean
    res = _run([str(py), "-m", "pip", "list", "--format", "freeze"], root)
    installed = {line.split("==")[0].lower() for line in res.stdout.splitlines()}
    assert {"itire", "filterpy", "numpy", "scipy", "python-can"} <= installed
    assert not installed & {"matplotlib", "tqdm", "pillow", "contourpy", "fonttools", "kiwisolver"}
    # the filters itire uses, from the installed filterpy: a causal Kalman smoothing of a load step
    code = (
        "from itire.estimator.smoothing import ForceSmoother\n"
        "s = ForceSmoother()\n"
        "out = [s.step(500.0 if k < 20 else 900.0, 10.0)[0] for k in range(40)]\n"
        "assert abs(out[15] - 500) < 5 and abs(out[-1] - 900) < 5, out\n"
    )
    res = _run([str(py), "-I", "-c", code], root)
    assert res.returncode == 0, res.stderr[-2000:]
    # pip check knows of filterpy's declared matplotlib and of nothing else
    res = _run([str(py), "-m", "pip", "check"], root)
    assert res.stdout.strip().splitlines() == ["filterpy 1.4.5 requires matplotlib, which is not installed."]


def test_lean_install_runs_the_logger_and_the_demo(lean):
    root, venv, py = lean
    assert _run([str(py), "-c", "import matplotlib"], root).returncode != 0
    assert _run([str(py), "-c", "import tqdm"], root).returncode != 0
    itire = str(venv / "bin" / "itire")
    work = root / "work"
    work.mkdir()
    assert _run([itire, "demo", "--help"], work).returncode == 0
    res = _run(
        [itire, "run", "--config", str(root / "src" / "examples" / "itire.yaml"), "--db", "run.db",
         "--simulate", "drive-demo", "--speed", "10", "--until-done", "--duration", "120"],
        work,
    )  # fmt: skip
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    with sqlite3.connect(work / "run.db") as con:
        assert con.execute("SELECT count(*) FROM revolutions").fetchone()[0] > 10
    res = _run([itire, "demo", "--db", "demo.db", "--seconds", "8"], work)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert "pip install 'itire[report]'" in res.stdout
    assert not (work / "itire-demo-report").exists()
    for cmd in (["report", "--db", "demo.db", "--session", "1", "--out", "rep"], ["paper", "--out", "paper"]):
        res = _run([itire, *cmd], work)
        assert res.returncode == 2, res.stderr
        assert res.stderr.count("\n") == 1 and "pip install 'itire[report]'" in res.stderr, res.stderr
        assert "Traceback" not in res.stderr
    assert not (work / "rep").exists() and not (work / "paper").exists()
