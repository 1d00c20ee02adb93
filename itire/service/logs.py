"""The logger's log lines: one structured line per event on stdout, secrets redacted.

Format: ``<UTC time>Z level=... logger=... event=NAME key=value ...`` (values with a space or
empty are quoted, floats with 6 significant digits). When journald is the stdout
(``$JOURNAL_STREAM``), the time stamp is replaced by the ``<N>`` syslog priority prefix that
journald understands. Every layer logs under ``itire.*`` (``itire.daq.reader``,
``itire.storage.writer``, ...), so :func:`setup_logging` catches them all; nothing is logged per
frame.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from typing import Any

from itire.redact import redact_text

log = logging.getLogger("itire.service")


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    s = str(v)
    return f'"{s}"' if (" " in s or not s) else s


def log_event(level: int, event: str, **fields: Any) -> None:
    """One structured log line of the service: ``event=NAME key=value ...``."""
    if log.isEnabledFor(level):
        log.log(level, " ".join([f"event={event}"] + [f"{k}={_fmt(v)}" for k, v in fields.items()]))


def one_line(exc: BaseException) -> str:
    """An exception as one line without secrets: ``Type: first line``."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return redact_text(f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__)


class StdoutFormatter(logging.Formatter):
    """``level=... logger=... message`` with a UTC time stamp, or journald's ``<N>`` prefix."""

    PRIO = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}

    def __init__(self, journal: bool) -> None:
        super().__init__()
        self.journal = journal

    def format(self, record: logging.LogRecord) -> str:
        msg = redact_text(record.getMessage())
        if record.exc_info:
            msg += " exc=" + _fmt(redact_text(self.formatException(record.exc_info).splitlines()[-1]))
        line = f"level={record.levelname.lower()} logger={record.name} {msg}"
        if self.journal:
            return f"<{self.PRIO.get(record.levelno, 6)}>{line}"
        ts = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
        return f"{ts}.{int(record.msecs):03d}Z {line}"


def setup_logging(verbose: int = 0, stream=None) -> None:
    """Structured lines on stdout for the ``itire`` and layer loggers (INFO, -v DEBUG)."""
    handler = logging.StreamHandler(stream or sys.stdout)
    handler.setFormatter(StdoutFormatter(bool(os.environ.get("JOURNAL_STREAM"))))
    lg = logging.getLogger("itire")  # every layer logs under itire.* (itire.daq.reader, ...)
    lg.handlers[:] = [handler]
    lg.setLevel(logging.DEBUG if verbose else logging.INFO)
    lg.propagate = False
