"""Quarter-bridge strain measurement and the ADC: pure, vectorised, exact (shared by sim and DAQ).

Circuit (one active gauge, 2-wire connection, bridge balanced at zero strain)::

    Vex+ --[ Rg (1 + GF eps) + 2 R_lead ]--A--[ R_c ]-- 0 V      (active half)
    Vex+ --[ R_c ]--------------------------B--[ R_c ]-- 0 V      (reference half: B = Vex/2)
    Vout = V_A - V_B

Both lead wires are in series with the gauge arm. The bridge ratio follows the Vishay
TN-507 convention: ``Vr = (Vout/Vex)_strained - (Vout/Vex)_unstrained`` (the DAQ zeroes
the bridge, so the lead/completion imbalance at zero strain is removed). With this wiring
tension gives ``Vr < 0``; for matched arms (``R_c = Rg + 2 R_lead``) the exact relation is
the textbook one::

    eps = -4 Vr / (GF (1 + 2 Vr)) * (1 + R_L / Rg),  R_L = 2 R_lead   (TN-507, 2-wire)

:func:`strain_from_ratio` is the exact inverse for any ``R_c`` (it reduces to the
textbook formula above when the arms are matched), times an optional shunt-calibration
factor.

ADC (bipolar, two's complement, ``bits`` bits, input range ``+/- full_scale_v`` after the
amplifier of gain ``gain``)::

    counts = clip(round(Vr * Vex * gain / full_scale_v * 2**(bits-1)), -2**(bits-1), 2**(bits-1) - 1)
    Vr     = counts / 2**(bits-1) * full_scale_v / (gain * Vex)

A count at either rail is flagged saturated (:func:`saturated`). With the defaults
(GF 2.1, 120 ohm, 0.5 ohm per lead, 2.5 V, gain 100, +/-1.5 V, 16 bits) one LSB is about
0.35 microstrain and the range about -11 390 (compression) to +11 660 (tension) microstrain.

Strain is in microstrain (``_ue``), tension positive, everywhere in this module's API.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from itire.errors import ConfigError
from itire.schema import Int, Num


@dataclass(frozen=True, slots=True)
class BridgeParams:
    """Quarter bridge + amplifier + ADC.

    Attributes
    ----------
    gauge_factor : GF of the gauge (e.g. 2.1 for a KFEL foil gauge).
    gauge_ohm : gauge resistance at zero strain, ohm.
    completion_ohm : each of the three completion resistors, ohm.
    lead_ohm : resistance of each of the two lead wires (both in the gauge arm), ohm.
    excitation_v : bridge excitation, V.
    gain : amplifier gain between the bridge output and the ADC.
    adc_bits : ADC resolution (signed counts).
    adc_full_scale_v : ADC input range +/- this, V.
    shunt_cal_factor : multiplies the strain returned by the inverse (from a shunt
        calibration; 1 = none).
    """

    gauge_factor: float = 2.1
    gauge_ohm: float = 120.0
    completion_ohm: float = 120.0
    lead_ohm: float = 0.5
    excitation_v: float = 2.5
    gain: float = 100.0
    adc_bits: int = 16
    adc_full_scale_v: float = 1.5
    shunt_cal_factor: float = 1.0

    def __post_init__(self) -> None:
        for name in ("gauge_factor", "gauge_ohm", "completion_ohm", "excitation_v", "gain",
                     "adc_full_scale_v", "shunt_cal_factor"):  # fmt: skip
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"{name}: must be a finite number > 0, got {v!r}")
        if not (
            isinstance(self.lead_ohm, int | float) and math.isfinite(self.lead_ohm) and self.lead_ohm >= 0
        ):
            raise ConfigError(f"lead_ohm: must be a finite number >= 0, got {self.lead_ohm!r}")
        if (
            not isinstance(self.adc_bits, int)
            or isinstance(self.adc_bits, bool)
            or not 2 <= self.adc_bits <= 32
        ):
            raise ConfigError(f"adc_bits: must be an integer in 2..32, got {self.adc_bits!r}")

    @property
    def lead_total_ohm(self) -> float:
        """Lead resistance in series with the gauge (two wires), ohm."""
        return 2.0 * self.lead_ohm

    @property
    def half_range(self) -> int:
        """``2**(bits-1)``."""
        return 1 << (self.adc_bits - 1)

    @property
    def count_min(self) -> int:
        return -self.half_range

    @property
    def count_max(self) -> int:
        return self.half_range - 1

    @property
    def ratio_per_count(self) -> float:
        """Bridge ratio Vr of one LSB (V/V)."""
        return self.adc_full_scale_v / (self.gain * self.excitation_v * self.half_range)

    @property
    def ue_per_count(self) -> float:
        """Small-signal strain resolution at zero strain, microstrain per LSB."""
        q = self.ratio_per_count
        return float(abs(strain_from_ratio(-q, self) - strain_from_ratio(q, self)) / 2.0)


def ratio_from_strain(strain_ue: np.ndarray | float, p: BridgeParams) -> np.ndarray:
    """Exact (nonlinear) bridge ratio ``Vr = Vout/Vex`` (balanced, V/V) from strain (microstrain).

    With the arm resistance ``R = R0 + dR`` (``R0 = Rg + 2 R_lead``, ``dR = Rg GF eps``)::

        Vr = R_c/(R + R_c) - R_c/(R0 + R_c) = -R_c dR / ((R0 + R_c + dR)(R0 + R_c))

    (the right-hand form has no cancellation). Shapes: any; tension gives ``Vr < 0``.
    """
    d_r = np.array(strain_ue, dtype=float)  # a copy: modified in place below
    d_r *= p.gauge_ohm * p.gauge_factor * 1e-6
    s0 = p.gauge_ohm + p.lead_total_ohm + p.completion_ohm
    den = d_r + s0
    np.divide(d_r, den, out=d_r)
    d_r *= -p.completion_ohm / s0
    return d_r


def strain_from_ratio(vr: np.ndarray | float, p: BridgeParams) -> np.ndarray:
    """Exact inverse of :func:`ratio_from_strain` (lead-corrected), times ``shunt_cal_factor``.

    ``dR = -Vr (R0 + R_c)^2 / (R_c + Vr (R0 + R_c))`` and ``eps = dR / (Rg GF)``; for matched
    arms (``R_c = R0``) this is exactly the TN-507 formula. Returns microstrain, same shape.
    """
    vr = np.asarray(vr, dtype=float)
    s0 = p.gauge_ohm + p.lead_total_ohm + p.completion_ohm
    den = vr * s0
    den += p.completion_ohm
    out = np.array(vr, dtype=float)
    out /= den
    out *= -s0 * s0 / (p.gauge_ohm * p.gauge_factor) * 1e6 * p.shunt_cal_factor
    return out


def strain_textbook(vr: np.ndarray | float, p: BridgeParams) -> np.ndarray:
    """TN-507 quarter-bridge formula with the 2-wire lead correction (microstrain).

    ``eps = -4 Vr / (GF (1 + 2 Vr)) (1 + R_L/Rg)``; exact when ``R_c = Rg + R_L``.
    """
    vr = np.asarray(vr, dtype=float)
    return -4.0 * vr / (p.gauge_factor * (1.0 + 2.0 * vr)) * (1.0 + p.lead_total_ohm / p.gauge_ohm) * 1e6


def counts_from_ratio(vr: np.ndarray | float, p: BridgeParams) -> np.ndarray:
    """ADC counts (int32, clipped to the rails) from the bridge ratio."""
    x = np.array(vr, dtype=float)
    x /= p.ratio_per_count
    np.rint(x, out=x)
    np.clip(x, p.count_min, p.count_max, out=x)
    return x.astype(np.int32)


def ratio_from_counts(counts: np.ndarray | int, p: BridgeParams) -> np.ndarray:
    """Bridge ratio (V/V) of ADC counts."""
    return np.asarray(counts, dtype=float) * p.ratio_per_count


def counts_from_strain(strain_ue: np.ndarray | float, p: BridgeParams) -> np.ndarray:
    """Strain (microstrain) -> bridge -> ADC counts (int32)."""
    return counts_from_ratio(ratio_from_strain(strain_ue, p), p)


def strain_from_counts(counts: np.ndarray | int, p: BridgeParams) -> np.ndarray:
    """ADC counts -> microstrain: the exact inverse of the chain (what the DAQ reports)."""
    return strain_from_ratio(ratio_from_counts(counts, p), p)


def saturated(counts: np.ndarray | int, p: BridgeParams) -> np.ndarray:
    """True where a count sits at either ADC rail."""
    c = np.asarray(counts)
    return (c <= p.count_min) | (c >= p.count_max)


def strain_range_ue(p: BridgeParams) -> tuple[float, float]:
    """The strain (microstrain) at the negative and positive rails: (min, max) measurable."""
    a = float(strain_from_counts(p.count_max, p))  # Vr > 0: compression
    b = float(strain_from_counts(p.count_min, p))  # Vr < 0: tension
    return min(a, b), max(a, b)


def rails_ue(p: BridgeParams) -> tuple[float, float, float]:
    """``(lower, upper, lsb)``: the strain (microstrain) of the extreme counts and of one count,
    for flagging samples at the rails of a strain CSV (``itire.estimator.pipeline``)."""
    lo, hi = strain_from_counts(np.array([p.count_min, p.count_max]), p)
    return float(min(lo, hi)), float(max(lo, hi)), float(p.ue_per_count)


def _b(default: float, lo: float, hi: float, what: str):
    return Field(default, ge=lo, le=hi, description=f"{what} ({lo:g} .. {hi:g})")


class BridgeSection(BaseModel):
    """The ``bridge:`` section of a configuration or scenario: :class:`BridgeParams` as a schema
    (pydantic, unknown keys refused, documented ranges)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    gauge_factor: Num = Field(2.1, gt=0, le=500, description="gauge factor GF (0 .. 500)")
    gauge_ohm: Num = _b(120.0, 1.0, 1e5, "gauge resistance at zero strain, ohm")
    completion_ohm: Num = _b(120.0, 1.0, 1e5, "each completion resistor, ohm")
    lead_ohm: Num = _b(0.5, 0.0, 1e4, "each of the two lead wires, ohm")
    excitation_v: Num = Field(2.5, gt=0, le=100, description="bridge excitation, V (0 .. 100)")
    gain: Num = Field(100.0, gt=0, le=1e6, description="amplifier gain (0 .. 1e6)")
    adc_bits: Int = Field(16, ge=2, le=32, description="ADC resolution, bits (2 .. 32)")
    adc_full_scale_v: Num = Field(1.5, gt=0, le=100, description="ADC input range +/- this, V (0 .. 100)")
    shunt_cal_factor: Num = _b(1.0, 0.1, 10.0, "strain multiplier from a shunt calibration")

    def params(self, base: BridgeParams | None = None) -> BridgeParams:
        """:class:`BridgeParams` of the keys given here over ``base`` (all keys without a base)."""
        if base is None:
            return BridgeParams(**self.model_dump())
        return BridgeParams(**{**_fields_of(base), **self.model_dump(exclude_unset=True)})


def _fields_of(obj) -> dict[str, Any]:
    from dataclasses import fields

    return {f.name: getattr(obj, f.name) for f in fields(obj)}
