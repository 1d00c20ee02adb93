"""Fault injection for the fault campaign: the ``ITIRE_FAULT`` test hooks, off by default.

``ITIRE_FAULT`` (or :attr:`itire.service.core.ServiceOptions.fault`) is a comma-separated list:

``worker-crash@S``
    the estimation worker raises ``S`` seconds after READY (a dead worker: exit 1);
``hang@S``
    the main loop stops pinging the watchdog and stalls (systemd's watchdog then kills and
    restarts the service);
``clock-step@S:+OFFSET``
    ``S`` seconds after READY the process's wall clock (``time.time``/``time_ns``, seen by every
    Python reader: python-can's timestamps, the writer, the session times) is stepped by
    ``OFFSET`` seconds, as an NTP step would. The service's timing (ticks, watchdog, rates, the
    stop deadline) uses the monotonic clock only, so a step changes timestamps, never timing.

A malformed entry, and an entry whose name is none of these (:data:`FAULT_NAMES`), is a
:class:`~itire.errors.ConfigError` naming it (the unknown one with the known names): a typo in a
fault plan must not run a campaign that injects nothing. :func:`parse_faults` is pure;
:func:`step_wall_clock` is the only function here with an effect.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from itire.errors import ConfigError

#: every fault name ``ITIRE_FAULT`` knows (the entries of the module docstring)
FAULT_NAMES = ("worker-crash", "hang", "clock-step")

#: the process's real wall clocks, before any step
REAL_TIME = time.time
REAL_TIME_NS = time.time_ns


@dataclass(frozen=True, slots=True)
class FaultPlan:
    """The faults to inject, each as seconds after READY (None: not injected).

    Attributes
    ----------
    worker_crash_s : the estimation worker raises this long after READY.
    hang_s : the main loop stops pinging the watchdog this long after READY.
    clock_step : (seconds after READY, offset in s) of a wall-clock step.
    """

    worker_crash_s: float | None = None
    hang_s: float | None = None
    clock_step: tuple[float, float] | None = None


def fault_time(spec: str | None, kind: str) -> float | None:
    """Seconds after READY of the fault ``kind`` (``worker-crash``, ``hang``) in ``spec``, or None."""
    if not spec:
        return None
    for part in spec.split(","):
        name, _, at = part.strip().partition("@")
        if name == kind:
            try:
                return float(at or 0.0)
            except ValueError:
                raise ConfigError(f"ITIRE_FAULT: {part!r}: expected {kind}@SECONDS") from None
    return None


def clock_step(spec: str | None) -> tuple[float, float] | None:
    """``clock-step@S:+OFFSET`` of ``spec``: (S, OFFSET) seconds, or None."""
    if not spec:
        return None
    for part in spec.split(","):
        name, _, arg = part.strip().partition("@")
        if name == "clock-step":
            at, _, off = arg.partition(":")
            try:
                return float(at or 0.0), float(off)
            except ValueError:
                raise ConfigError(f"ITIRE_FAULT: {part!r}: expected clock-step@SECONDS:+OFFSET") from None
    return None


def check_fault_names(spec: str | None) -> None:
    """Raise :class:`~itire.errors.ConfigError` for the first entry of ``spec`` whose name is not
    one of :data:`FAULT_NAMES` (empty entries, e.g. of a trailing comma, are skipped)."""
    if not spec:
        return
    for part in spec.split(","):
        entry = part.strip()
        name = entry.partition("@")[0]
        if entry and name not in FAULT_NAMES:
            known = ", ".join(FAULT_NAMES)
            raise ConfigError(f"ITIRE_FAULT: {entry!r}: unknown fault {name!r} (known: {known})")


def parse_faults(spec: str | None) -> FaultPlan:
    """The :class:`FaultPlan` of an ``ITIRE_FAULT`` value (None or empty: no fault).

    Raises
    ------
    ConfigError
        An entry names an unknown fault, or its argument is malformed.
    """
    check_fault_names(spec)
    return FaultPlan(
        worker_crash_s=fault_time(spec, "worker-crash"),
        hang_s=fault_time(spec, "hang"),
        clock_step=clock_step(spec),
    )


def step_wall_clock(offset_s: float) -> None:
    """Test hook: every later ``time.time()``/``time.time_ns()`` of this process is ``offset_s`` off."""
    off_ns = int(offset_s * 1e9)
    time.time = lambda: REAL_TIME() + offset_s  # type: ignore[assignment]
    time.time_ns = lambda: REAL_TIME_NS() + off_ns  # type: ignore[assignment]
