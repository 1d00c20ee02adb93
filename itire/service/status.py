"""The logger's status file: one JSON document, atomically replaced, read by ``itire monitor``.

Written by the service's main loop every ``status_interval_s`` (default 1 s) to
``$STATE_DIRECTORY/status.json`` under systemd, else beside the SQLite database (or the path
given with ``--status``). Readers never see a half-written file (:func:`itire.fileio.write_atomic`).

Shape (all keys always present; numbers are floats or ints, times epoch seconds)::

    {"version": 1, "time": ..., "pid": ..., "state": "starting|running|stopping|stopped|failed",
     "session": 3, "uptime_s": ..., "source": "virtual:itire-demo", "database": "sqlite:///...",
     "counters": {...}, "writer": {...},
     "wheels": {"w1": {"frames": n, "frames_per_s": x, "gaps": n, "missing_samples": n,
                       "revolutions": n, "revolutions_per_s": x,
                       "last": {"revolution": k, "t": ..., "fz_n": ..., "fx_n": ..., "speed_mps": ...,
                                "fz_smooth_n": ..., "fx_smooth_n": ...} | null,
                       "alerts": [{"rule": ..., "severity": ..., "value": ..., "count": n,
                                   "first_seen_s": ..., "message": ...}]}},
     "alerts": [... every open alert, incl. wheel "*" (storage) ...],
     "message": "..."}
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

from itire.fileio import write_atomic

STATUS_VERSION = 1
STATUS_NAME = "status.json"


def _clean(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    return obj


def write_status(path: str | Path, status: dict[str, Any]) -> None:
    """Write ``status`` as JSON to ``path`` atomically (NaN/inf become null)."""
    write_atomic(path, json.dumps(_clean(status), separators=(",", ":")))


def read_status(path: str | Path) -> dict[str, Any] | None:
    """The status document, or None when there is none (yet) or it cannot be parsed."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError:
        return None
    try:
        data = json.loads(text)
    except ValueError:
        return None
    return data if isinstance(data, dict) else None


def default_status_path(database: str | None = None) -> Path:
    """``$STATE_DIRECTORY/status.json``, else beside a SQLite database file, else ``./status.json``."""
    state = os.environ.get("STATE_DIRECTORY", "").split(":")[0]
    if state:
        return Path(state) / STATUS_NAME
    if database and "://" not in str(database):
        return Path(database).expanduser().resolve().parent / STATUS_NAME
    if database and str(database).startswith("sqlite:///"):
        return Path(str(database)[len("sqlite:///") :]).parent / STATUS_NAME
    return Path.cwd() / STATUS_NAME
