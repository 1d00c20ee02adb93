"""Tire-health alert rules: pure observation and hysteresis step functions, and a stateful engine.

Every rule turns what one revolution (all channels of one wheel, incl. ``fused``) or one DAQ
event shows into a number (an *observation*), and a pure step function
:func:`hysteresis_step` ``(spec, state, t, value, wheel) -> (state, alert | None)`` applies the
rule's raise/clear thresholds (hysteresis), its minimum number of revolutions and seconds
before raising and before clearing, and its de-duplication: one open alert per wheel and
rule, carrying a count (observations beyond the raise threshold) and first/last seen;
cleared once the value is back within the clear threshold for ``clear_revolutions``
observations in a row. :class:`AlertEngine` holds the states and feeds the rules.

Rules (``alerts:`` section of the YAML configuration; keys of each rule: ``enabled``,
``raise``, ``clear``, ``min_revolutions``, ``min_seconds``, ``clear_revolutions``,
``severity``, plus the rule-specific ones listed):

============================ ===================================================== =========
rule                         observation (per revolution unless noted)             direction
============================ ===================================================== =========
``overload``                 Fz of the wheel, N                                    above
``lift``                     Fz of the wheel, N (unloaded wheel)                   below
``friction``                 friction utilisation abs(Fx)/Fz                       above
``speed_mismatch``           (max - min)/median of the sensors' speeds             above
``rosette_disagreement``     (max - min)/median of the sensors' Fz                 above
``misfit``                   largest FRTM fit residual of the sensors, microstrain above
``contact_length``           measured / expected contact length; expected          above
                             ``coef_m * Fz**exponent`` (``coef_m`` configured, or
                             fitted over the first ``baseline_revolutions``)
``saturation``               1 if a sensor's estimate is flagged saturated (or a   above
                             DAQ ``saturated``/``node_saturation`` event came
                             within ``hold_s``)
``flat_channel``             1 if a DAQ ``flat_channel`` event came within         above
                             ``hold_s``
``frame_gap_rate``           DAQ ``gap`` events per minute over ``window_s``       above
``silent_node``              1 on a DAQ ``silent`` event, 0 on each newer          above
                             revolution of that wheel
``model_mismatch``           share of the wheel's sensor estimates flagged         above
                             ``poor_fit`` over its last ``window_revolutions``
                             revolutions (saturated ones left out: ``saturation``
                             speaks for them); observed once the window is full
``lateral_grip``             share of the friction limit used,                     above
                             sqrt(Fx**2 + Fy**2) / (``mu`` Fz); only revolutions
                             with a lateral estimate (finite Fy)
============================ ===================================================== =========

"Fz of the wheel" is the ``fused`` estimate when there is one, else the median of the
sensors'. :func:`friction_utilisation` is sqrt(Fx**2 + Fy**2) / Fz (the force vector in the
road plane over the normal load; ISO 8855 signs, the sign does not matter here); ``friction``
keeps the longitudinal share abs(Fx)/Fz. ``lateral_grip`` (defaults: ``mu`` 1.8, a Formula
Student slick on dry asphalt, raise at 0.9 and clear at 0.8 of it, held for 5 revolutions and
0.5 s) says the wheel stays near its friction limit: set ``mu`` to the tire's own.

The DAQ event kinds each rule listens to are the DAQ's own names
(``itire.records.DaqEvent.kind``, listed in ``daq/README.md``) and are configurable (``kinds``).

Flagged estimates and the load rules: the load rules (:data:`LOAD_RULES`: ``overload``, ``lift``,
``friction``, ``contact_length``, ``lateral_grip``) leave out every estimate carrying one of the flags of
``alerts.load_exclude_flags`` (default ``[poor_fit]``: a revolution the model does not explain
says nothing reliable about the load), the ``fused`` one included (fusion ORs its inliers'
flags); ``load_exclude_flags: []`` keeps them. The other rules see every estimate.
``model_mismatch`` then says that the wheel's estimates are being left out: a wrong tire file,
a rosette off its mount angle, a pressure far from the file's.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from statistics import median  # np.median's value on a few floats, without its fixed cost
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

from itire.errors import ConfigError
from itire.records import FLAG_NAMES, FLAG_POOR_FIT, FLAG_SATURATED, Alert, DaqEvent, Estimate
from itire.schema import NonNegNum, Num, PosInt, PosNum, validate

SEVERITIES = ("info", "warning", "critical")
FUSED = "fused"


@dataclass(frozen=True, slots=True)
class RuleSpec:
    """One rule's thresholds and timing. ``direction`` "above": raise when value > raise_at."""

    name: str
    raise_at: float
    clear_at: float
    direction: str = "above"
    enabled: bool = True
    min_revolutions: int = 3
    min_seconds: float = 0.0
    clear_revolutions: int = 3
    severity: str = "warning"
    label: str = ""
    unit: str = ""
    # rule-specific
    coef_m: float | None = None  # contact_length
    exponent: float = 0.5  # contact_length
    baseline_revolutions: int = 50  # contact_length
    window_s: float = 60.0  # frame_gap_rate
    hold_s: float = 5.0  # saturation / flat_channel
    window_revolutions: int = 20  # model_mismatch
    kinds: tuple[str, ...] = ()  # DAQ event kinds
    mu: float = 1.8  # lateral_grip: the tire-road friction coefficient (the limit's sqrt(Fx^2+Fy^2)/Fz)

    def beyond(self, v: float) -> bool:
        return v > self.raise_at if self.direction == "above" else v < self.raise_at

    def within_clear(self, v: float) -> bool:
        return v < self.clear_at if self.direction == "above" else v > self.clear_at


DEFAULT_RULES: dict[str, RuleSpec] = {
    r.name: r
    for r in (
        RuleSpec("overload", 6000.0, 5500.0, label="Fz", unit="N", severity="critical"),
        RuleSpec("lift", 200.0, 400.0, direction="below", label="Fz", unit="N"),
        RuleSpec("friction", 0.8, 0.7, label="|Fx|/Fz"),
        RuleSpec("speed_mismatch", 0.05, 0.03, label="speed spread", min_revolutions=5),
        RuleSpec("rosette_disagreement", 0.2, 0.1, label="Fz spread", min_revolutions=5),
        RuleSpec("misfit", 50.0, 30.0, label="fit residual", unit="ue", min_revolutions=5),
        RuleSpec("contact_length", 1.15, 1.08, label="contact length ratio", min_revolutions=10),
        RuleSpec(
            "saturation",
            0.5,
            0.5,
            label="saturated",
            min_revolutions=1,
            kinds=("saturated", "node_saturation"),
        ),
        RuleSpec(
            "flat_channel",
            0.5,
            0.5,
            label="flat channel",
            min_revolutions=1,
            severity="critical",
            kinds=("flat_channel", "flat"),
        ),
        RuleSpec(
            "frame_gap_rate", 6.0, 1.0, label="frame gaps", unit="/min", min_revolutions=1, kinds=("gap",)
        ),
        RuleSpec(
            "silent_node",
            0.5,
            0.5,
            label="node silent",
            min_revolutions=1,
            clear_revolutions=1,
            severity="critical",
            kinds=("silent",),
        ),
        RuleSpec(
            "model_mismatch",
            0.5,
            0.25,
            label="poor_fit share",
            min_revolutions=5,
            clear_revolutions=5,
            window_revolutions=20,
        ),
        RuleSpec("lateral_grip", 0.9, 0.8, label="share of grip used", min_revolutions=5, min_seconds=0.5),
    )
}

#: the rules that judge the load (they leave out estimates with ``load_exclude_flags``)
LOAD_RULES = frozenset({"overload", "lift", "friction", "contact_length", "lateral_grip"})

FIELD_OF = {"raise_": "raise_at", "clear": "clear_at"}


@dataclass(frozen=True, slots=True)
class AlertConfig:
    """The validated ``alerts:`` section."""

    rules: Mapping[str, RuleSpec] = field(default_factory=lambda: dict(DEFAULT_RULES))
    update_interval_s: float = 10.0  # an open alert is re-emitted (count, last seen) at most this often
    source: str = ""
    load_exclude_flags: int = FLAG_POOR_FIT  # estimates with any of these flags: out of LOAD_RULES

    def rule(self, name: str) -> RuleSpec:
        return self.rules[name]

    def thresholds(self) -> dict[str, tuple[str, float]]:
        """``{rule: (direction, raise threshold)}`` of the enabled rules (for ``summary``)."""
        return {n: (r.direction, r.raise_at) for n, r in self.rules.items() if r.enabled}


# --------------------------------------------------------------------------- the YAML schema
def _rule_body(v: Any) -> Any:
    """``overload: false`` disables a rule; ``overload:`` (null) keeps its defaults."""
    if v is None:
        return {}
    if isinstance(v, bool):
        return {"enabled": v}
    return v


def _kinds(v: Any) -> Any:
    return [v] if isinstance(v, str) else v


_Kinds = Annotated[tuple[Annotated[str, Field(strict=True)], ...], BeforeValidator(_kinds)]


class RuleKeys(BaseModel):
    """The keys of every rule (a key not given keeps the rule's default, :data:`DEFAULT_RULES`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    enabled: Annotated[bool, Field(strict=True)] | None = None
    raise_: Num | None = Field(None, alias="raise", description="raise threshold (the rule's unit)")
    clear: Num | None = Field(None, description="clear threshold (hysteresis)")
    min_revolutions: PosInt | None = Field(None, description="observations beyond raise before raising")
    min_seconds: NonNegNum | None = Field(None, description="seconds beyond raise before raising")
    clear_revolutions: PosInt | None = Field(None, description="observations within clear before clearing")
    severity: Literal["info", "warning", "critical"] | None = None


class ContactLengthKeys(RuleKeys):
    coef_m: PosNum | None = Field(None, description="expected length = coef_m * Fz**exponent; null: fitted")
    exponent: PosNum | None = None
    baseline_revolutions: PosInt | None = None


class EventRuleKeys(RuleKeys):
    kinds: _Kinds | None = Field(None, description="the DAQ event kinds the rule listens to")


class HoldRuleKeys(EventRuleKeys):
    hold_s: NonNegNum | None = Field(None, description="an event counts this long")


class GapRuleKeys(EventRuleKeys):
    window_s: PosNum | None = Field(None, description="events per minute over this window")


class MismatchRuleKeys(RuleKeys):
    window_revolutions: PosInt | None = Field(None, description="revolutions the share is taken over")


_FlagName = Literal[tuple(sorted(FLAG_NAMES.values()))]  # type: ignore[valid-type]


class GripRuleKeys(RuleKeys):
    mu: PosNum | None = Field(None, description="tire-road friction coefficient (raise/clear: shares of it)")


def _rule(keys: type[RuleKeys]):
    return Annotated[keys, BeforeValidator(_rule_body)]


class AlertsSection(BaseModel):
    """The ``alerts:`` section as written: one optional entry per rule. Add a rule key to its class."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    update_interval_s: PosNum = Field(10.0, description="an open alert is re-emitted at most this often, s")
    overload: _rule(RuleKeys) = RuleKeys()
    lift: _rule(RuleKeys) = RuleKeys()
    friction: _rule(RuleKeys) = RuleKeys()
    speed_mismatch: _rule(RuleKeys) = RuleKeys()
    rosette_disagreement: _rule(RuleKeys) = RuleKeys()
    misfit: _rule(RuleKeys) = RuleKeys()
    contact_length: _rule(ContactLengthKeys) = ContactLengthKeys()
    saturation: _rule(HoldRuleKeys) = HoldRuleKeys()
    flat_channel: _rule(HoldRuleKeys) = HoldRuleKeys()
    frame_gap_rate: _rule(GapRuleKeys) = GapRuleKeys()
    silent_node: _rule(EventRuleKeys) = EventRuleKeys()
    model_mismatch: _rule(MismatchRuleKeys) = MismatchRuleKeys()
    load_exclude_flags: tuple[_FlagName, ...] = Field(
        ("poor_fit",), description="estimates with any of these flags are left out of the load rules"
    )
    lateral_grip: _rule(GripRuleKeys) = GripRuleKeys()


def parse_alert_config(raw: Mapping[str, Any] | None, source: str = "") -> AlertConfig:
    """Validate the ``alerts:`` mapping of the configuration into an :class:`AlertConfig`.

    Missing rules and keys take :data:`DEFAULT_RULES`. Errors are one :class:`ConfigError`
    with every bad key, one line each naming the key path, e.g.
    ``itire.yaml: alerts.overload.raise: Input should be a valid number, got 'high'``.
    """
    pre = f"{source}: " if source else ""
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{pre}alerts: expected a mapping, got {type(raw).__name__}")
    section = validate(AlertsSection, dict(raw), source, prefix="alerts")
    rules = dict(DEFAULT_RULES)
    errors = []
    for name in DEFAULT_RULES:
        body: RuleKeys = getattr(section, name)
        changes = {FIELD_OF.get(k, k): v for k, v in body.model_dump(exclude_unset=True).items()}
        spec = replace(rules[name], **changes)
        if spec.direction == "above" and spec.clear_at > spec.raise_at:
            errors.append(
                f"{pre}alerts.{name}.clear: must be <= raise ({spec.raise_at:g}), got {spec.clear_at:g}"
            )
        if spec.direction == "below" and spec.clear_at < spec.raise_at:
            errors.append(
                f"{pre}alerts.{name}.clear: must be >= raise ({spec.raise_at:g}), got {spec.clear_at:g}"
            )
        rules[name] = spec
    if errors:
        raise ConfigError("\n".join(errors))
    exclude = 0
    for bit, flag in FLAG_NAMES.items():
        if flag in section.load_exclude_flags:
            exclude |= bit
    return AlertConfig(
        rules=rules,
        update_interval_s=float(section.update_interval_s),
        source=source,
        load_exclude_flags=exclude,
    )


# --------------------------------------------------------------------------- the step function
@dataclass(frozen=True, slots=True)
class RuleState:
    """State of one rule for one wheel."""

    open: bool = False
    run: int = 0  # consecutive observations beyond the raise threshold (while closed)
    run_since_s: float = math.nan
    clear_run: int = 0  # consecutive observations within the clear threshold (while open)
    first_seen_s: float = math.nan
    last_seen_s: float = math.nan
    count: int = 0
    worst: float = math.nan
    last: float = math.nan
    last_emit_s: float = math.nan


CLOSED = RuleState()


def _message(spec: RuleSpec, wheel: str, value: float, state: str) -> str:
    unit = f" {spec.unit}" if spec.unit else ""
    label = spec.label or spec.name
    if state == "cleared":
        cmp = "<" if spec.direction == "above" else ">"
        return f"{spec.name} on {wheel} cleared: {label} back {cmp} {spec.clear_at:g}{unit}"
    cmp = ">" if spec.direction == "above" else "<"
    return f"{spec.name} on {wheel}: {label} {value:.4g}{unit} {cmp} {spec.raise_at:g}{unit}"


def _alert(spec: RuleSpec, wheel: str, st: RuleState, state: str, t: float) -> Alert:
    return Alert(
        rule=spec.name,
        wheel=wheel,
        severity=spec.severity,
        state=state,
        first_seen_s=st.first_seen_s,
        last_seen_s=t if state == "cleared" else st.last_seen_s,
        count=st.count,
        value=st.worst,
        message=_message(spec, wheel, st.worst, state),
        extra={"last": st.last, "raise": spec.raise_at, "clear": spec.clear_at},
    )


def hysteresis_step(
    spec: RuleSpec,
    state: RuleState,
    t: float,
    value: float | None,
    wheel: str,
    update_interval_s: float = math.inf,
) -> tuple[RuleState, Alert | None]:
    """One observation of one rule for one wheel: the new state and the alert change, if any.

    Closed: ``min_revolutions`` consecutive observations beyond the raise threshold spanning at
    least ``min_seconds`` raise the alert (state ``open``, first seen = the first of them). Any
    observation not beyond the threshold restarts that count, so input flapping across the
    raise threshold never raises. Open: ``clear_revolutions`` consecutive observations within
    the clear threshold clear it; anything else restarts that count (no flapping while open);
    observations beyond the raise threshold add to ``count`` and move ``last_seen``; the open
    alert is re-emitted with its new count at most every ``update_interval_s``.
    A missing (None/NaN) observation changes nothing.
    """
    if value is None or not math.isfinite(value):
        return state, None
    v = float(value)
    worse = max if spec.direction == "above" else min
    if not state.open:
        if not spec.beyond(v):
            return (CLOSED if state.run else state), None
        run = state.run + 1
        since = t if state.run == 0 else state.run_since_s
        worst = v if state.run == 0 else worse(state.worst, v)
        if run >= spec.min_revolutions and t - since >= spec.min_seconds:
            st = RuleState(
                open=True, first_seen_s=since, last_seen_s=t, count=run, worst=worst, last=v, last_emit_s=t
            )
            return st, _alert(spec, wheel, st, "open", t)
        return replace(state, run=run, run_since_s=since, worst=worst, last=v), None
    # open
    if spec.within_clear(v):
        clear_run = state.clear_run + 1
        st = replace(state, clear_run=clear_run, last=v)
        if clear_run >= spec.clear_revolutions:
            return CLOSED, _alert(spec, wheel, st, "cleared", t)
        return st, None
    st = replace(state, clear_run=0, last=v)
    if spec.beyond(v):
        st = replace(st, count=st.count + 1, last_seen_s=t, worst=worse(st.worst, v))
        if t - st.last_emit_s >= update_interval_s:
            st = replace(st, last_emit_s=t)
            return st, _alert(spec, wheel, st, "open", t)
    return st, None


# --------------------------------------------------------------------------- observations (pure)
def _finite(xs: Iterable[float]) -> list[float]:
    return [float(x) for x in xs if x is not None and math.isfinite(x)]


def split_group(group: Sequence[Estimate]) -> tuple[Estimate | None, list[Estimate]]:
    """(the fused estimate or None, the per-sensor estimates) of one wheel's revolution."""
    fused = None
    sensors = []
    for e in group:
        if e.channel != FUSED:
            sensors.append(e)
        elif fused is None:
            fused = e
    return fused, sensors


def wheel_value(group: Sequence[Estimate], attr: str) -> float | None:
    """The fused estimate's ``attr`` if finite, else the median over the sensors."""
    fused, sensors = split_group(group)
    if fused is not None:
        v = getattr(fused, attr)
        if v is not None and math.isfinite(v):
            return float(v)
    vals = _finite(getattr(e, attr) for e in sensors)
    return median(vals) if vals else None


def observe_fz(group: Sequence[Estimate]) -> float | None:
    return wheel_value(group, "fz_n")


def observe_friction(group: Sequence[Estimate]) -> float | None:
    fz = wheel_value(group, "fz_n")
    fx = wheel_value(group, "fx_n")
    if fz is None or fx is None or fz <= 0:
        return None
    return abs(fx) / fz


def friction_utilisation(fx_n, fy_n, fz_n):
    """sqrt(Fx**2 + Fy**2) / Fz: the road-plane force over the normal load (dimensionless).

    Scalars or numpy arrays (broadcast), N each; NaN where Fz <= 0 or an input is NaN (a
    revolution without a lateral estimate has a NaN Fy: its utilisation is unknown, not
    abs(Fx)/Fz).
    """
    if type(fx_n) is float and type(fy_n) is float and type(fz_n) is float:  # one revolution's
        return float(np.hypot(fx_n, fy_n)) / fz_n if fz_n > 0 else math.nan
    fx, fy, fz = (np.asarray(a, dtype=float) for a in (fx_n, fy_n, fz_n))
    with np.errstate(invalid="ignore", divide="ignore"):
        mu = np.where(fz > 0, np.hypot(fx, fy) / np.where(fz > 0, fz, 1.0), np.nan)
    return float(mu) if mu.ndim == 0 else mu


def observe_grip(group: Sequence[Estimate], mu: float) -> float | None:
    """The wheel's share of its friction limit, sqrt(Fx**2 + Fy**2) / (mu Fz); None without Fy."""
    fz, fx, fy = (wheel_value(group, a) for a in ("fz_n", "fx_n", "fy_n"))
    if fz is None or fx is None or fy is None or fz <= 0:
        return None
    return friction_utilisation(fx, fy, fz) / mu


def relative_spread(values: Sequence[float]) -> float | None:
    """(max - min) / abs(median) of the finite values; None with fewer than two."""
    vals = _finite(values)
    if len(vals) < 2:
        return None
    med = abs(median(vals))
    if med == 0:
        return None
    return (max(vals) - min(vals)) / med


def observe_speed_mismatch(group: Sequence[Estimate]) -> float | None:
    return relative_spread([e.speed_mps for e in split_group(group)[1]])


def observe_rosette_disagreement(group: Sequence[Estimate]) -> float | None:
    return relative_spread([e.fz_n for e in split_group(group)[1]])


def observe_misfit(group: Sequence[Estimate]) -> float | None:
    vals = _finite(e.residual_ue for e in group)
    return max(vals) if vals else None


def observe_saturated(group: Sequence[Estimate]) -> float:
    return 1.0 if any(e.flags & FLAG_SATURATED for e in group) else 0.0


@dataclass(frozen=True, slots=True)
class ContactLawState:
    """Baseline fit of log(L) - exponent log(Fz) over the first revolutions of a wheel."""

    n: int = 0
    sum_log_coef: float = 0.0


def contact_length_step(
    spec: RuleSpec, state: ContactLawState, fz_n: float | None, length_m: float | None
) -> tuple[ContactLawState, float | None]:
    """(new baseline state, measured/expected contact length) for one revolution.

    expected = coef_m * Fz**exponent; coef_m from the configuration, or the geometric mean of
    L / Fz**exponent over the first ``baseline_revolutions`` (no observation until fitted).
    """
    if fz_n is None or length_m is None or not (fz_n > 0 and length_m > 0):
        return state, None
    if spec.coef_m is not None:
        return state, length_m / (spec.coef_m * fz_n**spec.exponent)
    if state.n < spec.baseline_revolutions:
        return ContactLawState(
            state.n + 1, state.sum_log_coef + math.log(length_m) - spec.exponent * math.log(fz_n)
        ), None
    coef = math.exp(state.sum_log_coef / state.n)
    return state, length_m / (coef * fz_n**spec.exponent)


def without_flags(group: Sequence[Estimate], mask: int) -> list[Estimate]:
    """The estimates of ``group`` carrying none of the flags in ``mask`` (all of them for 0)."""
    return list(group) if not mask else [e for e in group if not e.flags & mask]


def count_poor_fit(group: Sequence[Estimate]) -> tuple[int, int]:
    """(flagged ``poor_fit``, fitted) sensor estimates of one revolution of one wheel.

    Fitted: a sensor estimate (not ``fused``/``smoothed``) with a finite Fz that is not
    ``saturated`` (clipping sets ``poor_fit`` too, and has its own rule).
    """
    fitted = [
        e
        for e in split_group(group)[1]
        if e.channel != "smoothed" and math.isfinite(e.fz_n) and not e.flags & FLAG_SATURATED
    ]
    return sum(1 for e in fitted if e.flags & FLAG_POOR_FIT), len(fitted)


def mismatch_step(
    spec: RuleSpec, window: tuple[tuple[int, int], ...], group: Sequence[Estimate]
) -> tuple[tuple[tuple[int, int], ...], float | None]:
    """(new window, poor_fit share) for one revolution: the ``model_mismatch`` observation.

    ``window`` holds the (poor_fit, fitted) counts of the wheel's last revolutions with a fitted
    sensor (:func:`count_poor_fit`), at most ``spec.window_revolutions``; the share is the
    flagged fraction of all the window's fitted estimates, None until the window is full (the
    first revolutions alone do not make a share) and for a revolution without a fitted sensor.
    """
    poor, fitted = count_poor_fit(group)
    if fitted == 0:
        return window, None
    window = (window + ((poor, fitted),))[-spec.window_revolutions :]
    if len(window) < spec.window_revolutions:
        return window, None
    return window, sum(p for p, _ in window) / sum(n for _, n in window)


def gap_rate_per_min(times: Sequence[float], t: float, window_s: float) -> float:
    """Gap events per minute in ``(t - window_s, t]``."""
    n = sum(1 for x in times if t - window_s < x <= t)
    return n * 60.0 / window_s


# --------------------------------------------------------------------------- the engine
REVOLUTION_RULES = {
    "overload": observe_fz,
    "lift": observe_fz,
    "friction": observe_friction,
    "speed_mismatch": observe_speed_mismatch,
    "rosette_disagreement": observe_rosette_disagreement,
    "misfit": observe_misfit,
}


class AlertEngine:
    """Holds the rule states per wheel and turns revolutions and DAQ events into alert changes.

    Feed either whole revolutions (:meth:`process_revolution`, all channels of one wheel
    and revolution) or single estimates (:meth:`feed`, grouped by wheel and revolution; a
    group is evaluated when the wheel's next revolution starts, or by :meth:`finish`), and
    DAQ events (:meth:`process_event`). Each returns the :class:`~itire.records.Alert`
    changes (raised/updated ``open``, ``cleared``), to be stored and published.
    """

    def __init__(self, config: AlertConfig | None = None) -> None:
        self.config = config or AlertConfig()
        self.states: dict[tuple[str, str], RuleState] = {}
        self.contact: dict[str, ContactLawState] = {}
        self.mismatch: dict[str, tuple[tuple[int, int], ...]] = {}
        self.event_times: dict[tuple[str, str], deque[float]] = {}
        self._groups: dict[str, tuple[int, list[Estimate]]] = {}

    def _step(self, rule: str, wheel: str, t: float, value: float | None) -> Alert | None:
        spec = self.config.rules[rule]
        if not spec.enabled:
            return None
        key = (rule, wheel)
        st, alert = hysteresis_step(
            spec, self.states.get(key, CLOSED), t, value, wheel, self.config.update_interval_s
        )
        self.states[key] = st
        return alert

    def _recent(self, rule: str, wheel: str, t: float, horizon_s: float) -> deque[float]:
        q = self.event_times.setdefault((rule, wheel), deque())
        while q and q[0] <= t - horizon_s:
            q.popleft()
        return q

    def process_revolution(self, group: Sequence[Estimate]) -> list[Alert]:
        """Evaluate every rule on one revolution of one wheel (its channels and ``fused``)."""
        if not group:
            return []
        wheel = group[0].wheel
        fused = split_group(group)[0]
        ref = fused or group[0]
        t = ref.t_peak_s if math.isfinite(ref.t_peak_s) else ref.t_end_s
        out: list[Alert | None] = []
        loads = without_flags(group, self.config.load_exclude_flags)
        for rule, observe in REVOLUTION_RULES.items():
            out.append(self._step(rule, wheel, t, observe(loads if rule in LOAD_RULES else group)))
        spec = self.config.rules["contact_length"]
        if spec.enabled:
            cst, ratio = contact_length_step(
                spec,
                self.contact.get(wheel, ContactLawState()),
                observe_fz(loads),
                wheel_value(loads, "contact_length_m"),
            )
            self.contact[wheel] = cst
            out.append(self._step("contact_length", wheel, t, ratio))
        sat = observe_saturated(group)
        if sat == 0.0 and self._recent("saturation", wheel, t, self.config.rules["saturation"].hold_s):
            sat = 1.0
        out.append(self._step("saturation", wheel, t, sat))
        flat = (
            1.0 if self._recent("flat_channel", wheel, t, self.config.rules["flat_channel"].hold_s) else 0.0
        )
        out.append(self._step("flat_channel", wheel, t, flat))
        gspec = self.config.rules["frame_gap_rate"]
        out.append(
            self._step(
                "frame_gap_rate",
                wheel,
                t,
                gap_rate_per_min(self._recent("frame_gap_rate", wheel, t, gspec.window_s), t, gspec.window_s),
            )
        )
        mspec = self.config.rules["model_mismatch"]
        if mspec.enabled:
            self.mismatch[wheel], share = mismatch_step(mspec, self.mismatch.get(wheel, ()), group)
            out.append(self._step("model_mismatch", wheel, t, share))
        grip = self.config.rules["lateral_grip"]
        if grip.enabled:
            out.append(self._step("lateral_grip", wheel, t, observe_grip(loads, grip.mu)))
        sil = self.states.get(("silent_node", wheel))
        if sil is None or not sil.open or not t <= sil.last_seen_s:  # svc: only data newer than the silence
            out.append(self._step("silent_node", wheel, t, 0.0))  # the node speaks
        return [a for a in out if a is not None]

    def process_event(self, ev: DaqEvent) -> list[Alert]:
        """Account for one DAQ event (saturation, flat channel, gap, silent node)."""
        wheel = ev.wheel or "*"
        out: list[Alert | None] = []
        for rule in ("saturation", "flat_channel", "frame_gap_rate", "silent_node"):
            spec = self.config.rules[rule]
            if ev.kind not in spec.kinds:
                continue
            if rule == "silent_node":
                out.append(self._step(rule, wheel, ev.time_s, 1.0))
                continue
            self.event_times.setdefault((rule, wheel), deque()).append(ev.time_s)
            if rule == "frame_gap_rate":
                q = self._recent(rule, wheel, ev.time_s, spec.window_s)
                out.append(self._step(rule, wheel, ev.time_s, gap_rate_per_min(q, ev.time_s, spec.window_s)))
            else:
                out.append(self._step(rule, wheel, ev.time_s, 1.0))
        return [a for a in out if a is not None]

    def feed(self, estimate: Estimate) -> list[Alert]:
        """Add one estimate; evaluates the wheel's previous revolution when a new one starts."""
        cur = self._groups.get(estimate.wheel)
        out: list[Alert] = []
        if cur is not None and cur[0] != estimate.revolution:
            out = self.process_revolution(cur[1])
            cur = None
        if cur is None:
            cur = (estimate.revolution, [])
            self._groups[estimate.wheel] = cur
        cur[1].append(estimate)
        return out

    def finish(self) -> list[Alert]:
        """Evaluate the revolutions still being grouped."""
        out: list[Alert] = []
        for wheel in sorted(self._groups):
            out += self.process_revolution(self._groups[wheel][1])
        self._groups.clear()
        return out

    def open_alerts(self) -> list[Alert]:
        """Snapshots of the alerts open now (for a status page or a final store)."""
        out = []
        for (rule, wheel), st in sorted(self.states.items()):
            if st.open:
                out.append(_alert(self.config.rules[rule], wheel, st, "open", st.last_seen_s))
        return out

    def run(self, estimates: Iterable[Estimate], events: Iterable[DaqEvent] = ()) -> list[Alert]:
        """Offline: evaluate a whole run (estimates grouped by wheel and revolution, events in time order).

        Open alerts at the end are re-emitted with their final count so that storage sees it.
        """
        groups: dict[tuple[str, int], list[Estimate]] = {}
        for e in estimates:
            groups.setdefault((e.wheel, e.revolution), []).append(e)
        items: list[tuple[float, int, Any]] = []
        for g in groups.values():
            fused = split_group(g)[0] or g[0]
            t = fused.t_peak_s if math.isfinite(fused.t_peak_s) else fused.t_end_s
            items.append((t, 1, g))
        for ev in events:
            items.append((ev.time_s, 0, ev))
        items.sort(key=lambda x: (x[0], x[1]))
        out: list[Alert] = []
        for _, kind, obj in items:
            out += self.process_event(obj) if kind == 0 else self.process_revolution(obj)
        out += self.open_alerts()
        return out
