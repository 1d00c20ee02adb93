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
      - {name: r1, mount_angle_deg: 0.0}
      - {name: r3, mount_angle_deg: 123.75}
    segments:
      - {revolutions: 10, fz_n: 500, speed_kmh: 10, slip_ratio: 0.02, mu_d: 0.55}
      - {revolutions: 5, fz_n: 500, speed_mps: 2.78, slip_ratio: 0.0, accel_mps2: 0.5}

A segment gives its speed as ``speed_mps`` (peripheral ``Omega R``) or ``speed_kmh``
(exactly one). Unknown keys and bad values are :class:`~itire.errors.ConfigError` naming the
source and the key path (``run.yaml: segments[2].fz_n: must be > 0, got -3.0``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from itire.daq.bridge import BridgeParams
from itire.errors import ConfigError, ItireError
from itire.layout import DEFAULT_LAYOUT, GRIDS, Rosette, SensorLayout
from itire.physics import frtm
from itire.physics.contact import ContactParams
from itire.tire import TireParams, parse_tire

KMH = 1.0 / 3.6

BUILTIN_SCENARIOS: tuple[str, ...] = (
    "paper-test-1",
    "paper-test-2",
    "paper-test-1-noisy",
    "paper-test-2-noisy",
    "drive-demo",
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
    """

    revolutions: int
    fz_n: float
    speed_mps: float
    slip_ratio: float
    mu_s: float = 0.8
    mu_d: float = 0.55
    accel_mps2: float = 0.0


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
            raise ConfigError(f"{source}: sample_rate_hz: must be > 0, got {self.sample_rate_hz!r}")
        if self.modes < 2:
            raise ConfigError(f"{source}: n_modes: must be >= 2, got {self.modes!r}")
        if self.grid_points < 2 * (self.modes + 1):
            raise ConfigError(
                f"{source}: grid_points: {self.grid_points} too coarse for {self.modes} modes "
                f"(need >= {2 * (self.modes + 1)})"
            )
        if not self.layout.rosettes:
            raise ConfigError(f"{source}: layout: at least one rosette is required")
        for i, seg in enumerate(self.segments):
            _check_segment(seg, f"{source}: segments[{i}]")
        return self


def _check_segment(seg: Segment, where: str) -> None:
    if not isinstance(seg.revolutions, int) or isinstance(seg.revolutions, bool) or seg.revolutions < 1:
        raise ConfigError(f"{where}.revolutions: must be an integer >= 1, got {seg.revolutions!r}")
    for name in ("fz_n", "speed_mps", "slip_ratio", "mu_s", "mu_d", "accel_mps2"):
        v = getattr(seg, name)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ConfigError(f"{where}.{name}: expected a finite number, got {v!r}")
    if seg.fz_n <= 0:
        raise ConfigError(f"{where}.fz_n: must be > 0, got {seg.fz_n!r}")
    if seg.speed_mps <= 0:
        raise ConfigError(f"{where}.speed_mps: must be > 0, got {seg.speed_mps!r}")
    if not abs(seg.slip_ratio) < 1:
        raise ConfigError(f"{where}.slip_ratio: must be in (-1, 1), got {seg.slip_ratio!r}")
    if seg.mu_d < 0:
        raise ConfigError(f"{where}.mu_d: must be >= 0, got {seg.mu_d!r}")
    if seg.mu_s < seg.mu_d:
        raise ConfigError(f"{where}.mu_s: must be >= mu_d ({seg.mu_d!r}), got {seg.mu_s!r}")


# ---------------------------------------------------------------------------------------------
# From YAML / dict
# ---------------------------------------------------------------------------------------------

_SCENARIO_KEYS = {
    "name", "description", "sample_rate_hz", "strain_model", "n_modes", "grid_points",
    "start_angle_rad", "lateral_poisson", "lateral_offset_ue", "shear_ue",
    "tire", "contact", "measurement", "layout", "segments",
}  # fmt: skip
_SEGMENT_KEYS = {f.name for f in fields(Segment)} | {"speed_kmh"}


def _num(value: Any, where: str, integer: bool = False) -> float | int:
    if isinstance(value, bool):
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    if integer:
        if isinstance(value, int) or (isinstance(value, float) and value.is_integer()):
            return int(value)
        raise ConfigError(f"{where}: expected an integer, got {value!r}")
    if isinstance(value, int | float):
        v = float(value)
    else:
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ConfigError(f"{where}: must be finite, got {value!r}")
    return v


def _mapping(value: Any, where: str) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__}")
    return value


def _unknown(data: dict, known: set[str], where: str) -> None:
    for key in data:
        if key not in known:
            raise ConfigError(f"{where}: unknown key {key!r} (expected some of: {', '.join(sorted(known))})")


def _dataclass_from(
    cls,
    data: dict,
    where: str,
    ints: tuple[str, ...] = (),
    strs: tuple[str, ...] = (),
    bools: tuple[str, ...] = (),
    optional: tuple[str, ...] = (),
    passthrough: tuple[str, ...] = (),
):
    known = {f.name for f in fields(cls)}
    _unknown(data, known, where)
    kw = {}
    for k, v in data.items():
        if k in passthrough:
            kw[k] = v
        elif k in optional and v is None:
            kw[k] = None
        elif k in strs:
            if not isinstance(v, str):
                raise ConfigError(f"{where}.{k}: expected a string, got {v!r}")
            kw[k] = v
        elif k in bools:
            if not isinstance(v, bool):
                raise ConfigError(f"{where}.{k}: expected true or false, got {v!r}")
            kw[k] = v
        else:
            kw[k] = _num(v, f"{where}.{k}", integer=k in ints)
    try:
        return cls(**kw)
    except ItireError as exc:
        raise ConfigError(f"{where}.{exc}") from None


def _segment(data: Any, where: str) -> Segment:
    data = _mapping(data, where)
    _unknown(data, _SEGMENT_KEYS, where)
    for req in ("revolutions", "fz_n"):
        if req not in data:
            raise ConfigError(f"{where}: missing key {req!r}")
    if ("speed_mps" in data) == ("speed_kmh" in data):
        raise ConfigError(f"{where}: give exactly one of 'speed_mps' or 'speed_kmh'")
    kw: dict[str, Any] = {}
    for k, v in data.items():
        if k == "speed_kmh":
            kw["speed_mps"] = _num(v, f"{where}.speed_kmh") * KMH
        else:
            kw[k] = _num(v, f"{where}.{k}", integer=k == "revolutions")
    kw.setdefault("slip_ratio", 0.0)
    seg = Segment(**kw)
    _check_segment(seg, where)
    return seg


def _layout(data: Any, where: str) -> SensorLayout:
    if not isinstance(data, list) or not data:
        raise ConfigError(f"{where}: expected a non-empty list of rosettes")
    rosettes = []
    names: set[str] = set()
    for i, item in enumerate(data):
        w = f"{where}[{i}]"
        item = _mapping(item, w)
        _unknown(item, {"name", "mount_angle_deg", "mount_angle_rad", "grids"}, w)
        name = item.get("name")
        if not isinstance(name, str) or not name or "." in name:
            raise ConfigError(f"{w}.name: expected a rosette name without '.', got {name!r}")
        if name in names:
            raise ConfigError(f"{w}.name: duplicate rosette {name!r}")
        names.add(name)
        if "mount_angle_deg" in item and "mount_angle_rad" in item:
            raise ConfigError(f"{w}: give one of mount_angle_deg or mount_angle_rad")
        if "mount_angle_deg" in item:
            angle = math.radians(_num(item["mount_angle_deg"], f"{w}.mount_angle_deg"))
        else:
            angle = _num(item.get("mount_angle_rad", 0.0), f"{w}.mount_angle_rad")
        grids = item.get("grids", list(GRIDS))
        if not isinstance(grids, list) or not grids or any(g not in GRIDS for g in grids):
            raise ConfigError(f"{w}.grids: expected a list of {', '.join(GRIDS)}, got {grids!r}")
        rosettes.append(Rosette(name, angle, tuple(grids)))
    return SensorLayout(tuple(rosettes))


def scenario_from_dict(data: dict, source: str) -> Scenario:
    """Validate a mapping (a parsed scenario file) into a :class:`Scenario`.

    Raises
    ------
    ConfigError
        Unknown key or bad value, naming ``source`` and the key path.
    """
    data = _mapping(data, source)
    _unknown(data, _SCENARIO_KEYS, source)
    if "segments" not in data:
        raise ConfigError(f"{source}: missing key 'segments'")
    segs = data["segments"]
    if not isinstance(segs, list) or not segs:
        raise ConfigError(f"{source}: segments: expected a non-empty list")
    kw: dict[str, Any] = {
        "segments": tuple(_segment(s, f"{source}: segments[{i}]") for i, s in enumerate(segs))
    }
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{source}: name: expected a string, got {name!r}")
    kw["name"] = name
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ConfigError(f"{source}: description: expected a string")
    kw["description"] = desc
    if "strain_model" in data:
        sm = data["strain_model"]
        if sm not in frtm.STRAIN_MODELS:
            raise ConfigError(
                f"{source}: strain_model: expected one of {', '.join(frtm.STRAIN_MODELS)}, got {sm!r}"
            )
        kw["strain_model"] = sm
    for k in ("sample_rate_hz", "start_angle_rad", "lateral_poisson", "lateral_offset_ue", "shear_ue"):
        if k in data:
            kw[k] = _num(data[k], f"{source}: {k}")
    for k in ("n_modes", "grid_points"):
        if k in data and not (k == "n_modes" and data[k] is None):
            kw[k] = _num(data[k], f"{source}: {k}", integer=True)
    if "tire" in data:
        kw["tire"] = parse_tire(_mapping(data["tire"], f"{source}: tire"), f"{source}: tire")
    if "contact" in data:
        kw["contact"] = _dataclass_from(
            ContactParams, _mapping(data["contact"], f"{source}: contact"), f"{source}: contact",
            ints=("patch_points", "sc_modes"), strs=("patch_law",), optional=("k_x",),
        )  # fmt: skip
    if "measurement" in data:
        where = f"{source}: measurement"
        meas = dict(_mapping(data["measurement"], where))
        if "bridge" in meas:
            meas["bridge"] = _dataclass_from(
                BridgeParams,
                _mapping(meas["bridge"], f"{where}.bridge"),
                f"{where}.bridge",
                ints=("adc_bits",),
            )
        kw["measurement"] = _dataclass_from(
            MeasurementParams, meas,
            where, bools=("ideal",), passthrough=("bridge",),
        )  # fmt: skip
        _check_measurement(kw["measurement"], f"{source}: measurement")
    if "layout" in data:
        kw["layout"] = _layout(data["layout"], f"{source}: layout")
    return Scenario(**kw).validate(source)


def _check_measurement(m: MeasurementParams, where: str) -> None:
    for k in ("noise_ue_rms", "offset_spread_ue"):
        if getattr(m, k) < 0:
            raise ConfigError(f"{where}.{k}: must be >= 0, got {getattr(m, k)!r}")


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
        try:
            text = p.read_text()
        except OSError as exc:
            raise ConfigError(f"{p}: cannot read scenario file: {exc.strerror or exc}") from None
        source = str(p)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{source}: not valid YAML: {str(exc).splitlines()[0]}") from None
    scenario = scenario_from_dict(data, source)
    if overrides:
        known = {f.name for f in fields(Scenario)}
        for k in overrides:
            if k not in known:
                raise ConfigError(f"{source}: override: unknown scenario field {k!r}")
        scenario = replace(scenario, **overrides).validate(source)
    return scenario
