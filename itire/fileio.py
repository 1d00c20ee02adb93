"""Atomic file output: a temporary file beside the destination, renamed into place on success.

Every file itire writes (estimates, strain CSV, tire files, CAN logs, reports, the status
document) goes through :func:`write_atomic` or :func:`atomic_path`, so a reader never sees a
half-written file and a failure leaves the previous file (or none) in place.

The temporary file lives in the destination's folder (``os.replace`` is atomic only within one
file system), is hidden (``.tmp-XXXXXXXX-NAME``) and ends with the destination's name, so
writers that choose a format by suffix (python-can's ``can.Logger``: ``.blf``, ``.asc.gz``)
see the real one. The result gets the mode of the file it replaces, or ``0o644`` when new.
The rename is atomic, not durable: there is no ``fsync`` (the service rewrites its status file
every second; a power cut leaves the old or the new file, as the file system orders them).
"""

from __future__ import annotations

import os
import stat
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_path", "write_atomic"]

NEW_FILE_MODE = 0o644


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path that replaces ``path`` when the ``with`` block succeeds.

    The temporary file exists (empty) when the block starts; the block writes it by name
    (``open(tmp, "w")``, ``np.savetxt``, ``can.Logger(tmp)``, ``fig.savefig(tmp)``). On an
    exception the temporary file is removed and ``path`` is untouched.

    Raises
    ------
    FileNotFoundError, PermissionError, ... : the folder of ``path`` does not exist or is not
        writable (raised before the block runs).
    """
    dest = Path(path)
    fd, name = tempfile.mkstemp(prefix=".tmp-", suffix=f"-{dest.name}", dir=dest.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        try:
            mode = stat.S_IMODE(os.stat(dest).st_mode)
        except OSError:
            mode = NEW_FILE_MODE
        os.chmod(tmp, mode)
        os.replace(tmp, dest)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_atomic(path: str | os.PathLike[str], data: str | bytes) -> None:
    """Write ``data`` (text as UTF-8, or bytes) to ``path`` atomically (see :func:`atomic_path`)."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    with atomic_path(path) as tmp:
        tmp.write_bytes(raw)
