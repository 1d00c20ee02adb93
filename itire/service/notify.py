"""systemd integration without extra dependencies: ``sd_notify`` and the watchdog interval.

:class:`Notifier` sends ``sd_notify(3)`` datagrams (``READY=1``, ``WATCHDOG=1``, ``STATUS=...``,
``STOPPING=1``) to the AF_UNIX socket named by ``$NOTIFY_SOCKET`` (a path, or ``@name`` for the
abstract namespace). Without ``$NOTIFY_SOCKET`` every call is a no-op, so the same code runs under
systemd, in a terminal and in tests (which bind their own datagram socket and set the variable).

:func:`watchdog_interval` reads ``$WATCHDOG_USEC`` (and ``$WATCHDOG_PID``, which must be this
process when set) and returns half of it in seconds: systemd's recommended ping period.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

log = logging.getLogger(__name__)


class Notifier:
    """Send sd_notify messages to ``$NOTIFY_SOCKET`` (or the ``address`` given).

    Parameters
    ----------
    address : socket path (``@name``: abstract); default ``os.environ["NOTIFY_SOCKET"]``; None or
        empty disables notification.
    """

    def __init__(self, address: str | None = None, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        addr = env.get("NOTIFY_SOCKET", "") if address is None else address
        self.address: str | bytes | None = None
        if addr:
            self.address = "\0" + addr[1:] if addr.startswith("@") else addr
        self._sock: socket.socket | None = None
        self.sent: list[str] = []  # the last messages (for diagnostics), bounded
        self.errors = 0

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, *fields: str) -> bool:
        """Send one datagram ``"A=1\\nB=2"``; False when disabled or it failed (never raises or blocks)."""
        if self.address is None:
            return False
        msg = "\n".join(fields)
        try:
            if self._sock is None:
                # non-blocking: a receiver that does not read (its queue holds only
                # net.unix.max_dgram_qlen datagrams) must never stall the main loop
                self._sock = socket.socket(
                    socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK
                )
            self._sock.sendto(msg.encode("utf-8"), self.address)
        except OSError as exc:
            self.errors += 1
            if self.errors <= 3:
                log.warning("sd_notify to %r failed: %s", self.address, exc)
            return False
        self.sent = (self.sent + [msg])[-32:]
        return True

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1", *([f"STATUS={status}"] if status else []))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def stopping(self, status: str | None = None) -> bool:
        return self.notify("STOPPING=1", *([f"STATUS={status}"] if status else []))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def watchdog_interval(environ: Mapping[str, str] | None = None) -> float | None:
    """Half of ``$WATCHDOG_USEC`` in seconds, or None when the watchdog is off (or for another PID)."""
    env = os.environ if environ is None else environ
    usec = env.get("WATCHDOG_USEC", "").strip()
    if not usec:
        return None
    pid = env.get("WATCHDOG_PID", "").strip()
    if pid and pid != str(os.getpid()):
        return None
    try:
        value = int(usec)
    except ValueError:
        log.warning("WATCHDOG_USEC=%r is not an integer; watchdog pings off", usec)
        return None
    return value / 2e6 if value > 0 else None
