"""The import direction between the rooms, as pyproject.toml's ``[tool.importlinter]`` contracts say.

import-linter (grimp) finds a package's modules by walking its folder, but the layers live at the
repository root and are mapped into ``itire`` by setuptools' ``package-dir``; so the contracts run
on the installed layout of the checkout: a folder ``itire/`` of symlinks to the checkout's
``itire/*`` and its layer folders, put first on ``PYTHONPATH`` (grimp follows symlinks). A probe
module breaking a contract checks that the check can fail.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LAYERS = ("daq", "estimator", "storage", "simulator")
LINT = Path(sys.executable).with_name("lint-imports")


def installed_view(root: Path, probe: tuple[str, str] | None = None) -> Path:
    """``root/itire``: the installed layout as symlinks; ``probe`` = (layer, source) adds a module."""
    pkg = root / "itire"
    pkg.mkdir(parents=True)
    for entry in (REPO / "itire").iterdir():
        if entry.name != "__pycache__":
            (pkg / entry.name).symlink_to(entry)
    for layer in LAYERS:
        if probe is not None and probe[0] == layer:
            (pkg / layer).mkdir()
            for entry in (REPO / layer).iterdir():
                if entry.name != "__pycache__":
                    (pkg / layer / entry.name).symlink_to(entry)
            (pkg / layer / "_contract_probe.py").write_text(probe[1])
        else:
            (pkg / layer).symlink_to(REPO / layer)
    return root


def lint(view: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(view)}
    # run outside the checkout: import-linter puts the working directory first on sys.path
    return subprocess.run(
        [str(LINT), "--no-cache", str(REPO / "pyproject.toml")],
        cwd=view,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_view_is_the_installed_layout(tmp_path):
    view = installed_view(tmp_path / "view")
    out = subprocess.run(
        [
            sys.executable,
            "-c",
            "import itire.storage.db as d, itire.physics as p; print(d.__file__, p.__file__)",
        ],
        cwd=view,
        env={**os.environ, "PYTHONPATH": str(view)},
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert out == [str(view / "itire" / "storage" / "db.py"), str(view / "itire" / "physics" / "__init__.py")]


def test_import_contracts_are_kept(tmp_path):
    res = lint(installed_view(tmp_path / "view"))
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]
    kept = re.search(r"Contracts: (\d+) kept, 0 broken", res.stdout)
    assert kept is not None and int(kept.group(1)) >= 5, res.stdout[-2000:]


def test_a_broken_contract_fails(tmp_path):
    res = lint(installed_view(tmp_path / "view", probe=("estimator", "import can\n")))
    assert res.returncode == 1
    assert "itire.estimator._contract_probe -> can" in res.stdout
