"""A continuous DAQ time base across steps of the host's wall clock.

Frame timestamps are wall-clock time: python-can's ``msg.timestamp`` is SocketCAN's kernel stamp
(``CLOCK_REALTIME``) or, on the virtual bus, ``time.time()``; the silence check reads the same
clock. NTP (or an operator) can step that clock by seconds or hours in the middle of a drive.
Left alone, a step would look like a node that froze for an hour (+) or whose counter ran ahead
of its arrival time (−): a re-anchored time base, revolutions an hour apart, false silences.

Between two reads the difference ``wall − monotonic`` changes only by NTP's slewing (at most
0.5 ms per second); a change above ``threshold_s`` is a step. :class:`WallClockSteps` keeps the
sum of the steps seen and subtracts it from every timestamp and every host-time read, so the
DAQ's time base continues as if the clock had not moved (sample times stay right relative to the
session; the session's epoch is the clock before the first step). For ``hold_s`` after a step,
each frame is given whichever correction, the one before or after the step, puts it nearer the
corrected present: frames stamped before the step and still queued keep the old correction.
Pure and cheap: two clock reads per batch, numpy work only within ``hold_s`` of a step.
"""

from __future__ import annotations

import numpy as np


class WallClockSteps:
    """Detect wall-clock steps from ``(wall, monotonic)`` reads and remove them from timestamps.

    Parameters
    ----------
    threshold_s : a change of ``wall − monotonic`` between two reads above this is a step, s.
    hold_s : how long after a step frames may still carry the old clock, s (queued backlog).
    """

    def __init__(self, threshold_s: float = 0.05, hold_s: float = 60.0) -> None:
        self.threshold_s = float(threshold_s)
        self.hold_s = float(hold_s)
        self.correction = 0.0  # s, subtracted from wall-clock times (sum of the steps)
        self.steps: list[float] = []  # each step seen, s (+: the clock jumped forward)
        self._skew: float | None = None  # wall - monotonic of the current base (follows slewing)
        self._previous = 0.0  # the correction before the last step
        self._step_mono = -np.inf  # monotonic time of the last step

    def observe(self, wall: float, mono: float) -> float | None:
        """Take one clock read; returns the step (s) if this read shows one, else None."""
        skew = wall - mono
        if self._skew is None:
            self._skew = skew
            return None
        delta = skew - (self._skew + self.correction)
        if abs(delta) <= self.threshold_s:
            self._skew += delta  # slewing: follow it
            return None
        self._previous = self.correction
        self.correction += delta
        self._step_mono = mono
        self.steps.append(delta)
        return delta

    def now(self, wall: float, mono: float) -> float:
        """The corrected host time of a clock read (observes it first)."""
        self.observe(wall, mono)
        return wall - self.correction

    def correct(self, ts: np.ndarray, mono: float) -> np.ndarray:
        """Frame timestamps (wall clock, s) on the corrected time base; ``mono`` of the batch."""
        if not self.steps:
            return ts
        out = ts - self.correction
        if mono - self._step_mono < self.hold_s and out.size:
            present = mono + self._skew  # the corrected present
            old = ts - self._previous
            use_old = np.abs(old - present) < np.abs(out - present)
            if use_old.any():
                out = np.where(use_old, old, out)
        return out
