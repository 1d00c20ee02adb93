"""Electrical conversion: ADC counts -> microstrain, zero/tare, and rectangular-rosette analysis.

Counts go through :mod:`itire.daq.bridge`'s exact inverse (ADC -> bridge ratio -> quarter bridge
with its nonlinearity -> 2-wire lead correction -> shunt-calibration factor), then the
channel's zero (tare) is subtracted. The zero is in microstrain: an initial imbalance of the
gauge arm is a resistance (i.e. strain) offset, so subtracting it after the exact inverse is
exact. It comes from the configuration or is measured at start-up over N samples
(:func:`measure_zero`).

Rosette (rectangular, grids a = 0 deg ``circ``, b = 45 deg ``diag``, c = 90 deg ``lat``)::

    eps_1,2 = (eps_a + eps_c)/2 +/- sqrt(((eps_a - eps_b)^2 + (eps_b - eps_c)^2) / 2)
    theta_p = 1/2 atan2(2 eps_b - eps_a - eps_c, eps_a - eps_c)

``theta_p`` is the angle from grid a (circumferential) to the axis of ``eps_1``, positive
towards grid b; ``gamma_max = eps_1 - eps_2`` (engineering shear strain).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from itire.daq.bridge import BridgeParams, saturated, strain_from_counts


@dataclass(frozen=True, slots=True)
class Conversion:
    """Per-channel conversion of one wheel's C channels.

    Attributes
    ----------
    bridges : C :class:`~itire.daq.bridge.BridgeParams` (one per channel).
    zero_ue : (C,) microstrain subtracted after conversion (tare); zeros for none.
    """

    bridges: tuple[BridgeParams, ...]
    zero_ue: np.ndarray
    same_bridge: bool = field(init=False, default=False)  # one bridge for all channels: one vectorised call
    #: int16 counts: microstrain of every count of the one bridge (65536 values of the same exact
    #: inverse, 512 kB), so a block's conversion is one table look-up; None with mixed bridges
    table: np.ndarray | None = field(init=False, default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        same = len(set(self.bridges)) == 1
        object.__setattr__(self, "same_bridge", same)
        if same:
            object.__setattr__(self, "table", _strain_table(self.bridges[0]))

    @classmethod
    def uniform(cls, bridge: BridgeParams, n_channels: int, zero_ue: Sequence[float] | None = None):
        z = np.zeros(n_channels) if zero_ue is None else np.asarray(zero_ue, dtype=float)
        return cls(tuple([bridge] * n_channels), z)

    def with_zero(self, zero_ue: np.ndarray) -> Conversion:
        return Conversion(self.bridges, np.asarray(zero_ue, dtype=float).copy())

    def strain_ue(self, counts: np.ndarray) -> np.ndarray:
        """(N, C) counts -> (N, C) float64 microstrain (exact inverse, minus the zero)."""
        counts = np.asarray(counts)
        if self.table is not None and counts.dtype == np.int16:
            out = self.table[counts.view(np.uint16)]  # the same floats, one gather
            return out - self.zero_ue if self.zero_ue.any() else out
        elif self.same_bridge:
            out = strain_from_counts(counts, self.bridges[0])
        else:
            out = np.empty(counts.shape, dtype=float)
            for j, p in enumerate(self.bridges):
                out[:, j] = strain_from_counts(counts[:, j], p)
        return out - self.zero_ue

    def saturated(self, counts: np.ndarray) -> np.ndarray:
        """(N, C) bool: count at an ADC rail of its channel."""
        counts = np.asarray(counts)
        if self.same_bridge:
            return saturated(counts, self.bridges[0])
        return np.stack([saturated(counts[:, j], p) for j, p in enumerate(self.bridges)], axis=1)


@functools.lru_cache(maxsize=16)
def _strain_table(p: BridgeParams) -> np.ndarray:
    """Microstrain of every int16 count, indexed by the count's bits as uint16 (0..32767 the counts
    0..32767, 32768..65535 the counts -32768..-1)."""
    t = strain_from_counts(np.arange(65536, dtype=np.uint16).view(np.int16), p)
    t.flags.writeable = False
    return t


def measure_zero(strain_ue: np.ndarray) -> np.ndarray:
    """Zero (tare) per channel from (N, C) strain measured at rest: the median (robust to spikes)."""
    s = np.asarray(strain_ue, dtype=float)
    if s.ndim != 2 or s.shape[0] == 0:
        raise ValueError(f"need (N>0, C) samples to measure a zero, got {s.shape}")
    return np.median(s, axis=0)


@dataclass(frozen=True, slots=True)
class Principal:
    """Principal strains of a rectangular rosette, each (N,)."""

    eps1_ue: np.ndarray
    eps2_ue: np.ndarray
    theta_rad: np.ndarray  # from grid a (circ) to the eps1 axis, towards grid b
    gamma_max_ue: np.ndarray


def rosette_principal(eps_a: np.ndarray, eps_b: np.ndarray, eps_c: np.ndarray) -> Principal:
    """Principal strains and angle of a 0/45/90 rectangular rosette (microstrain, radians)."""
    a, b, c = (np.asarray(x, dtype=float) for x in (eps_a, eps_b, eps_c))
    mean = (a + c) / 2.0
    radius = np.sqrt(((a - b) ** 2 + (b - c) ** 2) / 2.0)
    theta = 0.5 * np.arctan2(2.0 * b - a - c, a - c)
    return Principal(mean + radius, mean - radius, theta, 2.0 * radius)


def strain_at_angle(eps1: np.ndarray, eps2: np.ndarray, theta_p: np.ndarray, angle: float) -> np.ndarray:
    """Normal strain along a direction at ``angle`` from grid a (strain transformation)."""
    d = angle - np.asarray(theta_p)
    return (eps1 + eps2) / 2.0 + (eps1 - eps2) / 2.0 * np.cos(2.0 * d)
