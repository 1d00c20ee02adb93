"""Output destinations, checked before any work is done or anything is stored.

A command that writes a file or a folder calls :func:`check_output_file` or
:func:`check_output_dir` first, so that ``--out`` into a missing or read-only folder (or
onto a file where a folder is wanted) is one line and exit 2 — before a long run, and before
``--db`` stores a session for a run that then could not write its result.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from itire.errors import InputError


def _probe(folder: Path, option: str, target: Path) -> None:
    """Create and remove a file in ``folder`` (root ignores permission bits; mounts may be read-only)."""
    try:
        fd, name = tempfile.mkstemp(prefix=".itire-probe-", dir=folder)
    except OSError as exc:
        why = exc.strerror or exc
        raise InputError(f"{option} {target}: cannot write into {str(folder)!r}: {why}") from None
    os.close(fd)
    os.unlink(name)


def check_output_file(path: str | Path, option: str = "--out") -> Path:
    """``path`` can be written: its folder exists and is writable, and it is not a folder."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{option} {p}: is a directory (expected a file name)")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{option} {p}: output directory {str(parent)!r} does not exist")
    _probe(parent, option, p)
    return p


def check_output_dir(path: str | Path, option: str = "--out") -> Path:
    """``path`` is a writable folder, or can be made one (its parent exists and is writable)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"{option} {p}: exists and is not a directory")
    if p.is_dir():
        _probe(p, option, p)
        return p
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{option} {p}: parent directory {str(parent)!r} does not exist")
    _probe(parent, option, p)
    return p
