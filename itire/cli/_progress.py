"""Progress bars for the long commands (estimate, calibrate, paper, report, sync): tqdm on stderr.

A bar is shown only when all of these hold:

* ``--no-progress`` was not given (:func:`add_argument` adds it);
* stderr is a terminal (a pipe, a file or the journal get no bar);
* the process is not a systemd service: ``JOURNAL_STREAM`` names stderr (systemd sets it to
  the device and inode of the journal stream it connected), or ``INVOCATION_ID`` is set and
  stdin is not a terminal (a service; a shell in a terminal that systemd started inherits
  ``INVOCATION_ID`` but has a terminal on stdin);
* tqdm is installed (it comes with the ``report`` extra; without it there is no bar, and no
  error).

:class:`Bar` is the one object the commands use: a tqdm bar, or a no-op with the same methods.
It also serves as the estimator's revolution-progress sink
(:func:`itire.estimator.pipeline.revolution_progress`: ``planned(n)``, ``done(n)``).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Iterable, Iterator
from typing import Any, TextIO, TypeVar

T = TypeVar("T")

NO_PROGRESS_HELP = "no progress bar (one is shown on stderr only when it is a terminal, never under systemd)"


def add_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--no-progress`` to a subcommand's parser."""
    parser.add_argument("--no-progress", action="store_true", help=NO_PROGRESS_HELP)


def _isatty(stream: Any) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


def under_systemd(stream: TextIO | None = None, environ: dict[str, str] | None = None) -> bool:
    """True when the process runs as a systemd service (see the module docstring)."""
    env = os.environ if environ is None else environ
    stream = sys.stderr if stream is None else stream
    journal = env.get("JOURNAL_STREAM", "")
    if journal:
        try:
            st = os.fstat(stream.fileno())
            dev, _, ino = journal.partition(":")
            if (int(dev), int(ino)) == (st.st_dev, st.st_ino):
                return True
        except (AttributeError, ValueError, OSError):
            return True  # cannot tell: stay quiet
    return bool(env.get("INVOCATION_ID")) and not _isatty(sys.stdin)


def enabled(args: argparse.Namespace | None = None, stream: TextIO | None = None) -> bool:
    """Whether to show a bar: not ``--no-progress``, stderr a terminal, not a systemd service."""
    if args is not None and getattr(args, "no_progress", False):
        return False
    stream = sys.stderr if stream is None else stream
    return _isatty(stream) and not under_systemd(stream)


class Bar:
    """A tqdm bar on stderr when ``show`` and tqdm is importable, else a no-op.

    Use as a context manager (closes the bar), :meth:`wrap` an iterable, or report work with
    :meth:`planned` (more to do: the total grows) and :meth:`done`.
    """

    def __init__(self, show: bool, desc: str | None = None, unit: str = "it", total: int | None = None):
        self._bar = None
        if show:
            try:
                from tqdm import tqdm
            except ImportError:  # the report extra is not installed: no bar
                return
            self._bar = tqdm(
                total=total, desc=desc, unit=unit, file=sys.stderr, leave=False, dynamic_ncols=True
            )

    @property
    def active(self) -> bool:
        return self._bar is not None

    def planned(self, n: int) -> None:
        """``n`` more units of work are known (the total grows by ``n``)."""
        if self._bar is not None:
            self._bar.total = (self._bar.total or 0) + int(n)
            self._bar.refresh()

    def done(self, n: int = 1) -> None:
        if self._bar is not None:
            self._bar.update(int(n))

    def describe(self, text: str) -> None:
        if self._bar is not None:
            self._bar.set_description_str(text)

    def wrap(self, items: Iterable[T]) -> Iterator[T]:
        """Iterate ``items``, one step per item (the total is ``len(items)`` when it has one)."""
        if self._bar is not None and hasattr(items, "__len__"):
            self.planned(len(items))  # type: ignore[arg-type]
        for x in items:
            yield x
            self.done()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Bar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def bar(
    args: argparse.Namespace | None, desc: str | None = None, unit: str = "it", total: int | None = None
) -> Bar:
    """The :class:`Bar` of a command: shown when :func:`enabled` says so."""
    return Bar(enabled(args), desc, unit, total)
