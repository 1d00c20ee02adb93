"""Typed records at the layer boundaries: frames -> SampleBlock -> Revolution -> Estimate -> rows/Alert.

All records are frozen, slotted dataclasses carrying numpy arrays (never one object per
sample). Units are SI unless the field name says otherwise; strain is in microstrain
(``_ue``), tension positive. Force signs: ``fz_n > 0`` is the normal load on the tire,
``fx_n > 0`` is traction (positive slip ratio = driving), ``fx_n < 0`` braking.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Quality flags of an estimate (bit mask, stored as an integer).
FLAG_OK = 0
FLAG_GAP = 1 << 0  # a frame gap fell inside the revolution (not estimated)
FLAG_SATURATED = 1 << 1  # a sample of the revolution hit the ADC rails
FLAG_POOR_FIT = 1 << 2  # FRTM-fit residual above its limit
FLAG_NO_N1 = 1 << 3  # SBFE on a signal without n = 1 content (bending strain)
FLAG_SHORT = 1 << 4  # fewer samples than the method needs
FLAG_NOT_CONVERGED = 1 << 5  # the nonlinear search did not converge
FLAG_SMOOTHED = 1 << 6  # values are Kalman/RTS smoothed
FLAG_OUTLIER = 1 << 7  # rejected by fusion (disagrees with the other sensors)

FLAG_NAMES = {
    FLAG_GAP: "gap",
    FLAG_SATURATED: "saturated",
    FLAG_POOR_FIT: "poor_fit",
    FLAG_NO_N1: "no_n1",
    FLAG_SHORT: "short",
    FLAG_NOT_CONVERGED: "not_converged",
    FLAG_SMOOTHED: "smoothed",
    FLAG_OUTLIER: "outlier",
}


def flag_names(flags: int) -> str:
    """``"gap|saturated"`` for a flag mask, ``""`` when no flag is set."""
    return "|".join(name for bit, name in FLAG_NAMES.items() if flags & bit)


@dataclass(frozen=True, slots=True)
class StrainRecord:
    """A strain time series: the strain-CSV contract in memory.

    Attributes
    ----------
    time_s : (N,) float64, strictly increasing, seconds.
    strain_ue : (N, C) float64, microstrain, tension positive; column j is ``channels[j]``.
    channels : C names ``<rosette>.<grid>`` (e.g. ``r1.circ``).
    angle_rad : (N,) float64 or None. The wheel's reference angle (the angle of the
        reference rosette ``r1`` from the contact-patch centre, in the direction of
        rotation, wrapped to [-pi, pi)); other rosettes add their mounting offset.
    source : where it came from (a path or a bus), for messages.
    """

    time_s: np.ndarray
    strain_ue: np.ndarray
    channels: tuple[str, ...]
    angle_rad: np.ndarray | None = None
    source: str = ""

    def channel(self, name: str) -> np.ndarray:
        return self.strain_ue[:, self.channels.index(name)]

    @property
    def sample_rate_hz(self) -> float:
        return float((len(self.time_s) - 1) / (self.time_s[-1] - self.time_s[0]))


@dataclass(frozen=True, slots=True)
class SampleBlock:
    """A contiguous block of samples of one wheel from the DAQ.

    ``counter0`` is the node's sample counter of the first row (unwrapped); a block never
    spans a gap: the DAQ starts a new block after one and sets ``gap_before``.
    """

    wheel: str
    channels: tuple[str, ...]
    counter0: int
    time_s: np.ndarray  # (N,) sample times anchored to bus time, s
    strain_ue: np.ndarray  # (N, C) microstrain
    saturated: np.ndarray  # (N, C) bool
    angle_rad: np.ndarray | None = None  # (N,) reference angle when the node sends it
    gap_before: bool = False
    pressure_pa: float = float("nan")  # the wheel's latest inflation pressure reading, Pa (gauge)
    temperature_c: float = float("nan")  # the node's latest status-frame temperature, degrees Celsius


@dataclass(frozen=True, slots=True)
class Revolution:
    """One wheel revolution of one channel, cut by the segmenter.

    The window spans one revolution centred on the contact-patch passage (the strain
    peak or angle = 0). ``theta_rad`` is each sample's angle from the patch centre
    (from the angle reference, or from the timing under a constant-speed assumption).
    """

    index: int
    channel: str
    time_s: np.ndarray  # (n,)
    strain_ue: np.ndarray  # (n,)
    theta_rad: np.ndarray  # (n,) angle from the patch centre, ~[-pi, pi)
    t_peak_s: float  # time of the patch-centre passage
    dt_turn_s: float  # revolution period used for the speed (Eq. 22)
    angle_referenced: bool  # theta from an angle reference (True) or timing (False)
    wheel: str = "w1"
    flags: int = FLAG_OK

    @property
    def t_start_s(self) -> float:
        return float(self.time_s[0])

    @property
    def t_end_s(self) -> float:
        return float(self.time_s[-1])


@dataclass(frozen=True, slots=True)
class Estimate:
    """Per-revolution estimate of one channel (or ``fused``)."""

    revolution: int
    channel: str
    t_start_s: float
    t_end_s: float
    fz_n: float  # normal load, N, > 0
    fx_n: float  # longitudinal force, N, > 0 traction
    speed_mps: float  # peripheral speed 2 pi R / dt_turn, m/s
    method: str
    patch_half_angle_rad: float = float("nan")
    contact_length_m: float = float("nan")
    residual_ue: float = float("nan")  # rms fit residual, microstrain
    flags: int = FLAG_OK
    wheel: str = "w1"
    t_peak_s: float = float("nan")
    fz_sd_n: float = float("nan")  # 1-sigma uncertainty of fz_n, N
    fx_sd_n: float = float("nan")  # 1-sigma uncertainty of fx_n, N
    noise_ue: float = float("nan")  # strain noise level measured from the data, microstrain rms
    misfit: float = float("nan")  # reduced chi-square of the residual against noise_ue (~1: model fits)
    pressure_pa: float = float("nan")  # inflation pressure the estimate used, Pa (gauge)
    temperature_c: float = float("nan")  # tire/node temperature beside it, degrees Celsius
    # Lateral (ISO 8855: x forward, y left, z up), NaN until the lateral fit fills them:
    fy_n: float = float("nan")  # lateral force, N, > 0 to the left
    fy_sd_n: float = float("nan")  # 1-sigma uncertainty of fy_n, N
    mz_nm: float = float("nan")  # aligning moment, N m, > 0 counter-clockwise seen from above
    mz_sd_nm: float = float("nan")  # 1-sigma uncertainty of mz_nm, N m
    slip_angle_rad: float = float("nan")  # ISO slip angle, rad (NaN where not identifiable)
    slip_angle_sd_rad: float = float("nan")  # 1-sigma uncertainty of slip_angle_rad, rad

    def as_row(self) -> dict[str, object]:
        """A flat dict for CSV/JSON output (the ``itire estimate`` contract)."""
        return {
            "revolution": self.revolution,
            "wheel": self.wheel,
            "channel": self.channel,
            "method": self.method,
            "t_start_s": self.t_start_s,
            "t_end_s": self.t_end_s,
            "t_peak_s": self.t_peak_s,
            "fz_n": self.fz_n,
            "fx_n": self.fx_n,
            "speed_mps": self.speed_mps,
            "patch_half_angle_rad": self.patch_half_angle_rad,
            "contact_length_m": self.contact_length_m,
            "residual_ue": self.residual_ue,
            "fz_sd_n": self.fz_sd_n,
            "fx_sd_n": self.fx_sd_n,
            "noise_ue": self.noise_ue,
            "misfit": self.misfit,
            "pressure_pa": self.pressure_pa,
            "temperature_c": self.temperature_c,
            "fy_n": self.fy_n,
            "fy_sd_n": self.fy_sd_n,
            "mz_nm": self.mz_nm,
            "mz_sd_nm": self.mz_sd_nm,
            "slip_angle_rad": self.slip_angle_rad,
            "slip_angle_sd_rad": self.slip_angle_sd_rad,
            "flags": self.flags,
            "flag_names": flag_names(self.flags),
        }


ESTIMATE_COLUMNS = tuple(Estimate(0, "", 0.0, 0.0, 0.0, 0.0, 0.0, "").as_row().keys())


@dataclass(frozen=True, slots=True)
class TruthRevolution:
    """What the simulator applied during one revolution (the ``*.truth.csv`` contract)."""

    revolution: int
    t_start_s: float
    t_end_s: float
    fz_n: float
    fx_n: float
    speed_mps: float
    patch_half_angle_rad: float
    slip_angle_rad: float = 0.0  # ISO slip angle applied, rad
    fy_n: float = 0.0  # lateral force applied, N, > 0 to the left (ISO 8855)
    mz_nm: float = 0.0  # aligning moment of the model, N m, > 0 counter-clockwise from above


@dataclass(frozen=True, slots=True)
class DaqEvent:
    """Something the DAQ noticed: a gap, a bus error, a reconnect, saturation."""

    time_s: float
    kind: str  # "gap", "duplicate", "out_of_order", "malformed", "bus_error", ...
    wheel: str | None = None
    count: int = 1
    detail: str = ""


@dataclass(frozen=True, slots=True)
class Alert:
    """A tire-health alert's state change (raised, updated or cleared)."""

    rule: str
    wheel: str
    severity: str  # "info" | "warning" | "critical"
    state: str  # "open" | "cleared"
    first_seen_s: float
    last_seen_s: float
    count: int
    value: float
    message: str
    extra: dict[str, float] = field(default_factory=dict)
