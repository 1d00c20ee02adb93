"""Simulation scenarios: segments of steady states, sensors, measurement chain; YAML files.

A scenario file is a YAML mapping (all keys optional except ``segments``)::

    name: my-run
    description: free text
    sample_rate_hz: 1000.0
    strain_model: bending          # or paper
    n_modes: null                  # null -> frtm.DEFAULT_MODES[strain_model]
    grid_points: 16384             # periodic strain grid per segment
    start_angle_rad: -3.141592653589793
    lateral_poisson: 0.3           # lat = -nu * circ + lateral_offset_ue
    lateral_offset_ue: 0.0
    shear_ue: 0.0                  # engineering shear gamma, diag = (circ + lat)/2 + gamma/2
    tire: {kw: 500000.0}           # tire-file keys (itire.tire), missing keys: Table 2
    contact: {patch_law: fixed, phi_r_ref: 0.15}   # ContactParams fields
    measurement: {ideal: false, noise_ue_rms: 5.0} # MeasurementParams fields
    layout:                        # rosettes; default itire.layout.DEFAULT_LAYOUT
      - {name: r1, mount_angle_deg: 0.0, lateral_offset_mm: 30.0}
      - {name: r3, mount_angle_deg: 123.75}
    side: left                     # the wheel's side of the car: mirrors the lateral offsets
    segments:
      - {revolutions: 10, fz_n: 500, speed_kmh: 10, slip_ratio: 0.02, mu_d: 0.55}
      - {revolutions: 5, fz_n: 500, speed_mps: 2.78, slip_ratio: 0.0, accel_mps2: 0.5}
      - {revolutions: 8, fz_n: 900, speed_kmh: 40, slip_angle_deg: 5.0, mu_s: 2.0, mu_d: 1.8}
      - {revolutions: 4, fz_n: 700, speed_kmh: 40, slip_angle_deg: [2, 4, 2, 0]}

A segment gives its speed as ``speed_mps`` (peripheral ``Omega R``) or ``speed_kmh``
(exactly one). Its slip angle (ISO 8855: ``alpha > 0`` gives ``Fy < 0``, to the right) is
``slip_angle_deg`` or ``slip_angle_rad`` (at most one; default 0): a number (steady) or a list
of one value per revolution (varying per revolution, e.g. a slalom). A segment with a slip
angle solves the combined-slip patch of :mod:`itire.physics.lateral`: its longitudinal force
is the one its ``slip_ratio`` gives in pure slip, and must stay below ``mu_d fz_n``. The
lateral bending strain is added to each rosette's ``circ`` grid at its lateral offset
(mirrored by ``side``; :mod:`itire.simulator.generate`).

Unknown keys and bad values are one :class:`~itire.errors.ConfigError` listing every error,
one line each naming the source and the key path
(``run.yaml: segments.2.fz_n: Input should be greater than 0, got -3``). The ranges are in
:class:`ScenarioSpec` and ``docs/input-ranges.md``; a drive longer than :data:`MAX_SAMPLES`
samples (or :data:`MAX_VALUES` samples x channels) is refused before anything is computed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from itire.daq.bridge import BridgeParams, BridgeSection
from itire.errors import ConfigError, ItireError
from itire.layout import DEFAULT_LAYOUT, Rosettes, SensorLayout, layout_of
from itire.physics import frtm
from itire.physics.contact import ContactParams
from itire.schema import Int, Num, error_lines, parse_yaml, plain, read_text
from itire.tire import TireParams

KMH = 1.0 / 3.6

BUILTIN_SCENARIOS: tuple[str, ...] = (
    "paper-test-1",
    "paper-test-2",
    "paper-test-1-noisy",
    "paper-test-2-noisy",
    "drive-demo",
    "skidpad",
    "slalom",
    "braking-in-a-turn",
)


@dataclass(frozen=True, slots=True)
class Segment:
    """A steady state held for a whole number of revolutions of the reference rosette.

    Attributes
    ----------
    revolutions : number of revolutions (>= 1).
    fz_n : normal load, N (> 0).
    speed_mps : peripheral speed ``Omega R`` at the segment start, m/s (> 0).
    slip_ratio : longitudinal slip (> 0 driving, < 0 braking).
    mu_s, mu_d : static and dynamic friction coefficients (``0 <= mu_d <= mu_s``).
    accel_mps2 : peripheral acceleration within the segment, m/s^2 (the speed ramps; the
        loads stay constant for the whole segment).
    slip_angle_rad : ISO 8855 slip angle, rad: a number (every revolution) or a tuple of one
        value per revolution (the loads then change at each revolution boundary).
    """

    revolutions: int
    fz_n: float
    speed_mps: float
    slip_ratio: float
    mu_s: float = 0.8
    mu_d: float = 0.55
    accel_mps2: float = 0.0
    slip_angle_rad: float | tuple[float, ...] = 0.0

    def slip_angle(self, j: int) -> float:
        """The slip angle of the segment's revolution ``j`` (0-based), rad."""
        a = self.slip_angle_rad
        return float(a[j]) if isinstance(a, tuple) else float(a)


@dataclass(frozen=True, slots=True)
class MeasurementParams:
    """The measurement chain: strain errors, quarter bridge and ADC (see :mod:`itire.daq.bridge`).

    With ``ideal=True`` the record holds the exact model strain (no noise, no ADC).
    Otherwise each channel's strain ``eps + offset + drift t + noise`` (microstrain) goes
    through the quarter bridge and the ADC; the record holds the exact inverse of the
    counts (what the DAQ reports) and the counts are kept.

    Attributes
    ----------
    noise_ue_rms : white noise, microstrain rms (seeded).
    offset_ue : offset added to every channel, microstrain.
    offset_spread_ue : rms of an extra random per-channel offset (seeded), microstrain.
    drift_ue_per_s : linear drift, microstrain per second.
    bridge : quarter bridge, amplifier and ADC (:class:`itire.daq.bridge.BridgeParams`; in YAML a
        ``bridge:`` mapping with the same keys as the DAQ configuration's bridge section).
    """

    ideal: bool = True
    noise_ue_rms: float = 0.0
    offset_ue: float = 0.0
    offset_spread_ue: float = 0.0
    drift_ue_per_s: float = 0.0
    bridge: BridgeParams = field(default_factory=BridgeParams)


@dataclass(frozen=True, slots=True)
class Scenario:
    """Everything :func:`itire.simulator.generate.simulate` needs.

    ``n_modes=None`` takes ``frtm.DEFAULT_MODES[strain_model]``. ``grid_points`` is the
    size of the periodic strain grid per segment (linear interpolation; 16384 points keep
    the error below 0.05 % of the peak for 400 modes). Lateral and diagonal grids: see
    :mod:`itire.simulator.generate`.
    """

    name: str
    segments: tuple[Segment, ...]
    sample_rate_hz: float = 1000.0
    strain_model: str = "bending"
    tire: TireParams = field(default_factory=TireParams)
    contact: ContactParams = field(default_factory=ContactParams)
    layout: SensorLayout = DEFAULT_LAYOUT
    measurement: MeasurementParams = field(default_factory=MeasurementParams)
    n_modes: int | None = None
    start_angle_rad: float = -math.pi
    grid_points: int = 16384
    lateral_poisson: float = 0.3
    lateral_offset_ue: float = 0.0
    shear_ue: float = 0.0
    description: str = ""
    side: str = "left"  # the wheel's side of the car (itire.layout.lateral_offset_y_m)

    @property
    def modes(self) -> int:
        return frtm.DEFAULT_MODES[self.strain_model] if self.n_modes is None else self.n_modes

    @property
    def revolutions(self) -> int:
        return sum(s.revolutions for s in self.segments)

    def validate(self, source: str = "<scenario>") -> Scenario:
        """Check cross-field consistency; raises ConfigError naming ``source``."""
        if not self.segments:
            raise ConfigError(f"{source}: segments: at least one segment is required")
        if self.strain_model not in frtm.STRAIN_MODELS:
            raise ConfigError(
                f"{source}: strain_model: expected one of {', '.join(frtm.STRAIN_MODELS)}, "
                f"got {self.strain_model!r}"
            )
        if not (self.sample_rate_hz > 0 and math.isfinite(self.sample_rate_hz)):
            raise ConfigError(f"{source}: sample_rate_hz: must be > 0, got {plain(self.sample_rate_hz)}")
        if self.modes < 2:
            raise ConfigError(f"{source}: n_modes: must be >= 2, got {plain(self.modes)}")
        if self.grid_points < 2 * (self.modes + 1):
            raise ConfigError(
                f"{source}: grid_points: {self.grid_points} too coarse for {self.modes} modes "
                f"(need >= {2 * (self.modes + 1)})"
            )
        if not self.layout.rosettes:
            raise ConfigError(f"{source}: layout: at least one rosette is required")
        if self.side not in ("left", "right"):
            raise ConfigError(f"{source}: side: expected 'left' or 'right', got {self.side!r}")
        for i, seg in enumerate(self.segments):
            _check_segment(seg, f"{source}: segments.{i}")
        self._check_size(source)
        return self

    def duration_s(self) -> float:
        """Length of the drive, s (inf when a segment's speed reaches zero)."""
        circ = 2.0 * math.pi * self.tire.R
        total = 0.0
        for seg in self.segments:
            d = circ * seg.revolutions
            disc = seg.speed_mps**2 + 2.0 * seg.accel_mps2 * d
            if disc <= 0:
                return math.inf
            total += 2.0 * d / (seg.speed_mps + math.sqrt(disc))
        return total

    def _check_size(self, source: str) -> None:
        """Refuse, before anything is allocated, a record that would not fit in memory."""
        samples = self.duration_s() * self.sample_rate_hz
        values = samples * len(self.layout.channels)
        if not math.isfinite(samples):
            return  # the timeline names the segment whose speed reaches zero
        if samples > MAX_SAMPLES or values > MAX_VALUES:
            raise ConfigError(
                f"{source}: segments: the drive is {self.duration_s():.4g} s = {samples:.4g} samples x "
                f"{len(self.layout.channels)} channels; at most {MAX_SAMPLES:g} samples and {MAX_VALUES:g} "
                "values (fewer revolutions, a lower sample rate, or several runs)"
            )


def _check_segment(seg: Segment, where: str) -> None:
    if not isinstance(seg.revolutions, int) or isinstance(seg.revolutions, bool) or seg.revolutions < 1:
        raise ConfigError(f"{where}.revolutions: must be an integer >= 1, got {plain(seg.revolutions)}")
    for name in ("fz_n", "speed_mps", "slip_ratio", "mu_s", "mu_d", "accel_mps2"):
        v = getattr(seg, name)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ConfigError(f"{where}.{name}: expected a finite number, got {plain(v)}")
    if seg.fz_n <= 0:
        raise ConfigError(f"{where}.fz_n: must be > 0, got {plain(seg.fz_n)}")
    if seg.speed_mps <= 0:
        raise ConfigError(f"{where}.speed_mps: must be > 0, got {plain(seg.speed_mps)}")
    if not abs(seg.slip_ratio) < 1:
        raise ConfigError(f"{where}.slip_ratio: must be in (-1, 1), got {plain(seg.slip_ratio)}")
    if seg.mu_d < 0:
        raise ConfigError(f"{where}.mu_d: must be >= 0, got {plain(seg.mu_d)}")
    if seg.mu_s < seg.mu_d:
        raise ConfigError(f"{where}.mu_s: must be >= mu_d ({plain(seg.mu_d)}), got {plain(seg.mu_s)}")
    angles = seg.slip_angle_rad if isinstance(seg.slip_angle_rad, tuple) else (seg.slip_angle_rad,)
    if isinstance(seg.slip_angle_rad, tuple) and len(angles) != seg.revolutions:
        raise ConfigError(
            f"{where}.slip_angle_rad: {len(angles)} values for {seg.revolutions} revolutions "
            "(one per revolution)"
        )
    for a in angles:
        if isinstance(a, bool) or not isinstance(a, int | float) or not abs(a) <= MAX_SLIP_ANGLE_RAD:
            raise ConfigError(
                f"{where}.slip_angle_rad: expected a number within "
                f"+-{math.degrees(MAX_SLIP_ANGLE_RAD):g} deg, got {plain(a)}"
            )


# ---------------------------------------------------------------------------------------------
# From YAML / dict: the pydantic schema (a new key is one line in its model)
# ---------------------------------------------------------------------------------------------

#: the largest slip angle a segment may ask for (a Formula Student tire peaks below 12 deg)
MAX_SLIP_ANGLE_RAD = math.radians(30.0)
_SlipAngle = Num | Annotated[list[Num], Field(min_length=1, max_length=1_000_000)]

#: bounds that keep a scenario's memory and time finite (checked before anything is computed)
MAX_SAMPLES = 20_000_000  # samples of the whole record (5.5 h at 1 kHz)
MAX_VALUES = 100_000_000  # samples x channels (800 MB of float64)


def _r(default, lo, hi, what: str, gt: bool = False):
    if gt:
        return Field(default, gt=lo, le=hi, description=f"{what} ({lo:g} < x <= {hi:g})")
    return Field(default, ge=lo, le=hi, description=f"{what} ({lo:g} .. {hi:g})")


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SegmentSpec(_Spec):
    """One segment as written: a steady state for a whole number of revolutions."""

    revolutions: Int = Field(ge=1, le=1_000_000, description="revolutions of the reference rosette")
    fz_n: Num = _r(..., 0.0, 50_000.0, "normal load, N", gt=True)
    speed_mps: Num | None = _r(None, 0.0, 150.0, "peripheral speed at the start, m/s", gt=True)
    speed_kmh: Num | None = _r(None, 0.0, 540.0, "the same in km/h (give one of the two)", gt=True)
    slip_ratio: Num = Field(0.0, gt=-1, lt=1, description="longitudinal slip (-1 < x < 1; > 0 driving)")
    mu_s: Num = _r(0.8, 0.0, 5.0, "static friction coefficient")
    mu_d: Num = _r(0.55, 0.0, 5.0, "dynamic friction coefficient (<= mu_s)")
    accel_mps2: Num = _r(0.0, -100.0, 100.0, "peripheral acceleration, m/s^2")
    slip_angle_deg: _SlipAngle | None = Field(
        None, description="ISO slip angle, deg (|x| <= 30): a number, or one per revolution"
    )
    slip_angle_rad: _SlipAngle | None = Field(None, description="the same in rad (give at most one)")

    @model_validator(mode="after")
    def _consistent(self) -> SegmentSpec:
        if (self.speed_mps is None) == (self.speed_kmh is None):
            raise PydanticCustomError("speed", "give exactly one of 'speed_mps' or 'speed_kmh'")
        if self.slip_angle_deg is not None and self.slip_angle_rad is not None:
            raise PydanticCustomError(
                "slip_angle", "give at most one of 'slip_angle_deg' or 'slip_angle_rad'"
            )
        deg = self.slip_angle_deg is not None
        given = self.slip_angle_deg if deg else self.slip_angle_rad
        values = given if isinstance(given, list) else [0.0 if given is None else given]
        limit = math.degrees(MAX_SLIP_ANGLE_RAD) if deg else MAX_SLIP_ANGLE_RAD
        bad = [v for v in values if not abs(v) <= limit]
        if bad:
            raise PydanticCustomError(
                "slip_angle", "slip_angle_{unit}: must be within +-{limit}, got {value}",
                {"unit": "deg" if deg else "rad", "limit": f"{limit:.4g}", "value": plain(bad[0])},
            )  # fmt: skip
        if isinstance(given, list) and len(given) != self.revolutions:
            raise PydanticCustomError(
                "slip_angle", "slip_angle_{unit}: {n} values for {revs} revolutions (one per revolution)",
                {"unit": "deg" if deg else "rad", "n": len(given), "revs": self.revolutions},
            )  # fmt: skip
        if self.mu_s < self.mu_d:
            raise PydanticCustomError("mu", "mu_s: must be >= mu_d ({mu_d}), got {mu_s}",
                                      {"mu_d": self.mu_d, "mu_s": self.mu_s})  # fmt: skip
        return self

    def segment(self) -> Segment:
        v = self.speed_mps if self.speed_mps is not None else self.speed_kmh * KMH
        scale = math.pi / 180.0 if self.slip_angle_deg is not None else 1.0
        given = self.slip_angle_deg if self.slip_angle_deg is not None else self.slip_angle_rad
        if isinstance(given, list):
            alpha: float | tuple[float, ...] = tuple(float(a) * scale for a in given)
            if len(set(alpha)) == 1:
                alpha = alpha[0]  # one value for every revolution: steady
        else:
            alpha = 0.0 if given is None else float(given) * scale
        return Segment(self.revolutions, float(self.fz_n), float(v), float(self.slip_ratio),
                       float(self.mu_s), float(self.mu_d), float(self.accel_mps2), alpha)  # fmt: skip


class ContactSpec(_Spec):
    """``contact:`` (:class:`itire.physics.contact.ContactParams` fields)."""

    patch_law: Literal["fixed", "self-consistent"] = "fixed"
    phi_r_ref: Num = Field(0.15, gt=0, lt=math.pi / 2, description="patch half-angle at fz_ref, rad")
    fz_ref: Num = _r(500.0, 0.0, 50_000.0, "reference load, N", gt=True)
    exponent: Num = _r(0.5, 0.0, 5.0, "exponent of the fixed law")
    slip_stiffness_n: Num = _r(7500.0, 0.0, 1e7, "slip stiffness at fz_ref, N per unit slip", gt=True)
    k_x: Num | None = _r(None, 0.0, 1e12, "bristle stiffness (overrides slip_stiffness_n)", gt=True)
    patch_points: Int = _r(100, 2, 10_000, "midpoints on the patch")
    sc_modes: Int = _r(400, 2, 5000, "modes of the self-consistent law")
    sc_phi_min: Num = _r(0.01, 0.0, math.pi / 2, "self-consistent bracket, rad", gt=True)
    sc_phi_max: Num = Field(1.2, gt=0, lt=math.pi / 2, description="self-consistent bracket, rad")


class MeasurementSpec(_Spec):
    """``measurement:`` (:class:`MeasurementParams` fields)."""

    ideal: Annotated[bool, Field(strict=True)] = True
    noise_ue_rms: Num = _r(0.0, 0.0, 1e4, "white noise, microstrain rms")
    offset_ue: Num = _r(0.0, -1e5, 1e5, "offset, microstrain")
    offset_spread_ue: Num = _r(0.0, 0.0, 1e4, "rms of a random per-channel offset, microstrain")
    drift_ue_per_s: Num = _r(0.0, -1e4, 1e4, "linear drift, microstrain per second")
    bridge: BridgeSection = BridgeSection()


class ScenarioSpec(_Spec):
    """A scenario file (see the module docstring)."""

    name: Annotated[str, Field(strict=True, min_length=1, max_length=200)] | None = None
    description: Annotated[str, Field(strict=True)] = ""
    sample_rate_hz: Num = _r(1000.0, 10.0, 200_000.0, "sample rate, Hz")
    strain_model: Literal["bending", "paper"] = "bending"
    n_modes: Int | None = _r(None, 2, 5000, "modes (null: the strain model's default)")
    grid_points: Int = _r(16384, 4, 1 << 20, "periodic strain grid per segment")
    start_angle_rad: Num = Field(-math.pi, description="r1's angle at t = 0, rad (any finite angle)")
    lateral_poisson: Num = _r(0.3, -1.0, 1.0, "lat = -nu circ + lateral_offset_ue")
    lateral_offset_ue: Num = _r(0.0, -1e5, 1e5, "microstrain")
    shear_ue: Num = _r(0.0, -1e5, 1e5, "engineering shear, microstrain")
    tire: TireParams = Field(default_factory=TireParams, description="tire-file keys (itire.tire)")
    contact: ContactSpec = ContactSpec()
    measurement: MeasurementSpec = MeasurementSpec()
    layout: Rosettes | None = None
    side: Literal["left", "right"] = Field("left", description="the wheel's side (mirrors lateral offsets)")
    segments: Annotated[list[SegmentSpec], Field(min_length=1, max_length=10_000)]


def scenario_from_dict(data: dict, source: str) -> Scenario:
    """Validate a mapping (a parsed scenario file) into a :class:`Scenario`.

    Raises
    ------
    ConfigError
        Every unknown key or bad value at once, one line each naming ``source`` and the key path.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping, got {type(data).__name__}")
    errors: list[str] = []
    spec = None
    try:
        spec = ScenarioSpec.model_validate(data)
    except ValidationError as exc:
        errors += error_lines(exc, source)
    except RecursionError:
        raise ConfigError(f"{source}: nested too deeply") from None
    if errors or spec is None:
        raise ConfigError("\n".join(errors))
    m = spec.measurement
    try:
        contact = ContactParams(**spec.contact.model_dump())
        measurement = MeasurementParams(
            m.ideal, m.noise_ue_rms, m.offset_ue, m.offset_spread_ue, m.drift_ue_per_s, m.bridge.params()
        )
    except ItireError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    scenario = Scenario(
        name=spec.name or Path(source).stem,
        segments=tuple(s.segment() for s in spec.segments),
        sample_rate_hz=float(spec.sample_rate_hz),
        strain_model=spec.strain_model,
        tire=spec.tire,
        contact=contact,
        layout=DEFAULT_LAYOUT if spec.layout is None else layout_of(spec.layout),
        measurement=measurement,
        n_modes=spec.n_modes,
        start_angle_rad=float(spec.start_angle_rad),
        grid_points=spec.grid_points,
        lateral_poisson=float(spec.lateral_poisson),
        lateral_offset_ue=float(spec.lateral_offset_ue),
        shear_ue=float(spec.shear_ue),
        description=spec.description,
        side=spec.side,
    )
    return scenario.validate(source)


def load_scenario(name_or_path: str | Path, **overrides: Any) -> Scenario:
    """A built-in scenario by name (:data:`BUILTIN_SCENARIOS`) or a YAML file.

    ``overrides`` replace fields of the result (e.g. ``strain_model="paper"``,
    ``measurement=MeasurementParams(ideal=False, noise_ue_rms=5.0)``).
    """
    name = str(name_or_path)
    if name in BUILTIN_SCENARIOS:
        text = resources.files("itire.simulator.scenarios").joinpath(f"{name}.yaml").read_text()
        source = f"built-in {name}"
    else:
        p = Path(name)
        if not p.is_file():
            raise ConfigError(
                f"{name}: unknown scenario: neither a built-in ({', '.join(BUILTIN_SCENARIOS)}) "
                "nor a readable file"
            )
        text = read_text(p, "scenario file")
        source = str(p)
    data = parse_yaml(text, source)
    scenario = scenario_from_dict(data, source)
    if overrides:
        known = {f.name for f in fields(Scenario)}
        for k in overrides:
            if k not in known:
                raise ConfigError(f"{source}: override: unknown scenario field {k!r}")
        scenario = replace(scenario, **overrides).validate(source)
    return scenario
