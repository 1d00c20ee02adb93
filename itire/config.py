"""The itire configuration: one YAML file validated at start-up into frozen settings.

Every section is a pydantic v2 model (``extra="forbid"``; adding a key is one annotated line
in its model). Where each section's model lives:

=============  =================================================================  ====================
section        model                                                              result
=============  =================================================================  ====================
``bus``        :class:`BusSection` (here; python-can keys pass through)           :class:`BusConfig`
``dbc``        a path (here)                                                      ``Config.dbc_path``
``wheels``     :class:`WheelSection` (here), rosettes :class:`itire.layout.RosetteSpec`,
               bridges :class:`BridgeSection`, ``zero`` :class:`ZeroSection`      :class:`WheelConfig`
``daq``        :class:`DaqConfig` / :class:`RecordingConfig` (here, themselves)   :class:`DaqConfig`
``storage``    ``itire.service.core.StorageSettings``                             mapping, parsed there
``alerts``     ``itire.health.AlertsSection``                                     mapping, parsed there
``estimator``  ``itire.service.estimation.EstimatorSettings``                     mapping, parsed there
``publish``    ``itire.daq.publish.PublishSettings``                              mapping, parsed there
=============  =================================================================  ====================

The last four sections are validated here too (:data:`SECTIONS` names their models), so that
:func:`load_config` reports every error of the file at once; their layers parse the mapping
again into their own settings. A wheel's validated section is kept as ``WheelConfig.spec``
(a new wheel key is read as ``wheel.spec.<key>``).

Sections (all documented with their defaults in ``examples/itire.yaml``):

``bus``
    keyword arguments passed straight to ``can.Bus(**bus)`` (``interface``, ``channel``,
    ``bitrate``, ``fd``, ``data_bitrate``, ... as python-can documents them). Keys that are
    not given are not invented: python-can then applies its own ``can.ini`` / ``CAN_*``
    environment configuration. Common keys are type-checked; ``interface`` must be one
    python-can knows.
``dbc``
    path of the node's DBC (relative to the config file); default the packaged ``daq/itire.dbc``.
``wheels``
    list of instrumented wheels: ``name``, ``node`` (node id in the CAN ID), ``sample_rate_hz``,
    ``tire`` (tire file, relative to the config file), ``side`` (``left`` | ``right``: which
    side of the car, mirroring the rosettes' lateral offsets; default from the name,
    :func:`default_side`), ``rosettes`` (name, mount angle, ``lateral_offset_mm`` from the
    band centreline, + toward the outboard sidewall),
    ``channels`` (channel ``<rosette>.<grid>`` -> DBC signal ``MESSAGE.SIGNAL``; default:
    the k-th rosette's grids on ``ITIRE_STRAIN_R<k>``), ``bridge`` (default bridge
    parameters, :class:`itire.daq.bridge.BridgeParams` fields), ``bridge_per_channel`` (overrides per
    channel), ``zero`` (``mode: none | config | startup``, ``samples``, ``values_ue``).
``daq``
    reader settings (queue size, batch size, reorder window, silence timeout, reconnect
    backoff) and ``recording`` (``path``, ``format`` blf/asc/log/mf4, ``max_bytes`` rotation).

Every error is a :class:`~itire.errors.ConfigError`, all errors of a file at once, one line
each naming the file and key path, e.g.
``itire.yaml: wheels.0.bridge.gauge_factor: Input should be greater than 0, got -2.1``.
A channel mapped to a signal that is not in the DBC is a start-up error.
``itire config check FILE`` validates a file; ``itire config schema`` prints the JSON Schema.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model, field_validator
from pydantic import dataclasses as pdc
from pydantic_core import PydanticCustomError

from itire.daq.bridge import BridgeParams, BridgeSection
from itire.errors import ConfigError, ItireError
from itire.layout import Rosettes, SensorLayout, layout_of
from itire.schema import (
    SETTINGS,
    Int,
    Name,
    NonNegInt,
    NonNegNum,
    Num,
    PosInt,
    PosNum,
    error_lines,
    load_yaml,
)
from itire.tire import TireParams, load_tire

RECORDING_FORMATS = ("blf", "asc", "log", "mf4")
ZERO_MODES = ("none", "config", "startup")
#: the wheel's sample clock, Hz (the same range as a strain CSV's)
SAMPLE_RATE_RANGE_HZ = (10.0, 200_000.0)


@dataclass(frozen=True, slots=True)
class BusConfig:
    """python-can keyword arguments (read-only)."""

    kwargs: MappingProxyType

    def bus_kwargs(self, **overrides: Any) -> dict[str, Any]:
        """A fresh dict for ``can.Bus(**...)``."""
        return {**self.kwargs, **overrides}

    @property
    def fd(self) -> bool:
        return bool(self.kwargs.get("fd", False))


@dataclass(frozen=True, slots=True)
class WheelConfig:
    """One instrumented wheel (one sensor node).

    ``channels[j]`` is carried by DBC signal ``signals[j]`` and converted with ``bridges[j]``.
    """

    name: str
    node: int
    sample_rate_hz: float
    layout: SensorLayout
    channels: tuple[str, ...]
    signals: tuple[str, ...]
    bridges: tuple[BridgeParams, ...]
    zero_mode: str = "none"
    zero_samples: int = 500
    zero_ue: tuple[float, ...] = ()
    tire_path: Path | None = None
    tire: TireParams = field(default_factory=TireParams)
    pressure: Any = None  # itire.daq.pressure.PressureConfig, None: the tire file's p0
    spec: WheelSection | None = None  # the wheel's section as validated (keys without a field here)
    side: str = "left"  # "left" | "right" of the car (ISO 8855 y of outboard: + left, - right)

    @property
    def sample_period_s(self) -> float:
        return 1.0 / self.sample_rate_hz


@pdc.dataclass(frozen=True, slots=True, config=SETTINGS)
class RecordingConfig:
    """``daq.recording``: a python-can log of every received frame (``path`` relative to the config)."""

    path: Annotated[Path, Field(description="capture file (relative to the configuration file)")]
    format: Literal["blf", "asc", "log", "mf4"] | None = Field(None, description="default: the path's suffix")
    max_bytes: NonNegInt = Field(0, description="rotate the file beyond this size (0: no rotation)")

    def __post_init__(self) -> None:
        if self.format is None:
            fmt = self.path.suffix.lstrip(".").lower() or "blf"
            if fmt not in RECORDING_FORMATS:
                raise PydanticCustomError(
                    "recording_format",
                    "format: expected one of blf, asc, log, mf4 (or a path with that suffix), got '{fmt}'",
                    {"fmt": fmt},
                )
            object.__setattr__(self, "format", fmt)


@pdc.dataclass(frozen=True, slots=True, config=SETTINGS)
class DaqConfig:
    """The ``daq:`` section (reader settings)."""

    queue_size: PosInt = Field(200_000, description="frames buffered between the receive thread and worker")
    batch_size: PosInt = Field(8192, description="frames decoded per batch (at most)")
    reorder_window: PosInt = Field(32, description="samples a late frame may lag")
    silence_timeout_s: PosNum = Field(1.0, description="no frame from a node this long: a silent event")
    reconnect_initial_s: PosNum = 0.05
    reconnect_max_s: PosNum = 5.0
    output_queue_size: PosInt = 1024
    batch_interval_s: NonNegNum = Field(0.05, description="a batch gathers this long (latency vs CPU)")
    socket_rcvbuf_bytes: NonNegInt = Field(8 << 20, description="socket receive buffer (0: leave)")
    bulk_receive: Annotated[bool, Field(strict=True)] = Field(
        True, description="SocketCAN: receive in bulk (recvmmsg) from python-can's raw socket"
    )
    recording: RecordingConfig | None = None

    def __post_init__(self) -> None:
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise PydanticCustomError("reconnect", "reconnect_max_s: must be >= reconnect_initial_s")


@dataclass(frozen=True, slots=True)
class Config:
    bus: BusConfig
    wheels: tuple[WheelConfig, ...]
    daq: DaqConfig
    dbc_path: Path | None = None
    storage: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    alerts: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    estimator: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    publish: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    source: str = "<config>"

    def wheel(self, name: str) -> WheelConfig:
        for w in self.wheels:
            if w.name == name:
                return w
        raise KeyError(name)

    def contract(self):
        """The :class:`itire.daq.codec.Contract` of the configured DBC."""
        from itire.daq.codec import Contract, default_contract

        return default_contract() if self.dbc_path is None else Contract(self.dbc_path)


# --------------------------------------------------------------------------- the YAML sections
class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _bus_interfaces() -> frozenset[str]:
    import can

    return frozenset(can.VALID_INTERFACES)


class BusSection(BaseModel):
    """``bus:`` python-can keyword arguments; the common ones are type-checked, others pass through."""

    model_config = ConfigDict(extra="allow", frozen=True)
    interface: Annotated[str, Field(strict=True)] | None = Field(None, description="python-can interface")
    channel: Annotated[str, Field(strict=True)] | Int | None = Field(None, description="e.g. can0, vcan0")
    bitrate: PosInt | None = None
    data_bitrate: PosInt | None = None
    fd: Annotated[bool, Field(strict=True)] | None = None
    receive_own_messages: Annotated[bool, Field(strict=True)] | None = None
    preserve_timestamps: Annotated[bool, Field(strict=True)] | None = None

    @field_validator("interface")
    @classmethod
    def _known_interface(cls, v: str | None) -> str | None:
        if v is not None and v not in _bus_interfaces():
            raise PydanticCustomError(
                "bus_interface",
                "unknown python-can interface '{v}' (known: {known})",
                {"v": v, "known": ", ".join(sorted(_bus_interfaces()))},
            )
        return v


class ZeroSection(_Section):
    """``zero:`` how each channel's zero offset is found."""

    mode: Literal["none", "config", "startup"] = Field("none", description="none | config | startup")
    samples: PosInt = Field(500, description="startup: the median of the first this many samples")
    values_ue: dict[str, Num] = Field({}, description="config: channel -> zero offset, microstrain")


_DEFAULT_ROSETTES = [  # as itire.layout.DEFAULT_LAYOUT (lateral offsets: docs/lateral.md)
    {"name": "r1", "mount_angle_deg": 0.0, "lateral_offset_mm": 30.0},
    {"name": "r2", "mount_angle_deg": 0.0, "lateral_offset_mm": -30.0},
    {"name": "r3", "mount_angle_deg": 123.75, "lateral_offset_mm": 0.0},
]

SIDES = ("left", "right")


def default_side(name: str) -> str:
    """The side of the car a wheel's name says: ``right`` for ``FR``, ``RR``, ``RF`` and names
    with ``right`` in them (any case, ``front-right``, ``rear_right``), else ``left`` (``FL``,
    ``RL``, ``front-left``, and names that say neither, such as ``w1``: give ``side:`` then)."""
    n = name.strip().lower()
    return "right" if n in ("fr", "rr", "rf") or "right" in n else "left"


def _b(default: float, lo: float, hi: float, what: str):
    return Field(default, ge=lo, le=hi, description=f"{what} ({lo:g} .. {hi:g})")


class WheelSection(_Section):
    """One entry of ``wheels:`` (one sensor node). Add a wheel key here (read it as ``wheel.spec.key``)."""

    name: Annotated[Name, Field(max_length=32, description="wheel name (default w1, w2, ...)")] | None = None
    node: Int = Field(0, ge=0, le=255, description="node id in the CAN IDs (0 .. the DBC's MaxNodes - 1)")
    sample_rate_hz: Num = _b(1000.0, *SAMPLE_RATE_RANGE_HZ, "the node's sample clock, Hz")
    tire: Annotated[str, Field(strict=True, min_length=1)] | None = Field(
        None, description="tire file (relative to the configuration file); default: the paper's Table 2"
    )
    side: Literal["left", "right"] | None = Field(
        None, description="side of the car (mirrors the rosettes' lateral offsets); default from the name"
    )
    rosettes: Rosettes = Field(default_factory=lambda: list(_DEFAULT_ROSETTES), validate_default=True)
    channels: dict[str, Annotated[str, Field(strict=True)]] = Field(
        {}, description="channel <rosette>.<grid> -> DBC signal MESSAGE.SIGNAL"
    )
    bridge: BridgeSection = BridgeSection()
    bridge_per_channel: dict[str, BridgeSection] = Field({}, description="channel -> bridge keys that differ")
    zero: ZeroSection = ZeroSection()
    pressure: dict[str, Any] | None = Field(
        None, description="live pressure: {constant_bar: X} or {dbc, message, signal} (itire.daq.pressure)"
    )


def _section_type(ref: str):
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


#: the sections validated by other layers: key -> "module:model" (imported on first use, so that the
#: configuration does not depend on those layers)
SECTIONS: dict[str, str] = {
    "storage": "itire.service.core:StorageSettings",
    "alerts": "itire.health:AlertsSection",
    "estimator": "itire.service.estimation:EstimatorSettings",
    "publish": "itire.daq.publish:PublishSettings",
}

_FILE_MODEL: type[BaseModel] | None = None


def config_model() -> type[BaseModel]:
    """The pydantic model of the whole configuration file (every section; for the JSON Schema)."""
    global _FILE_MODEL
    if _FILE_MODEL is None:
        extra = {k: (_section_type(ref) | None, None) for k, ref in SECTIONS.items()}
        _FILE_MODEL = create_model(
            "ItireConfig",
            __config__=ConfigDict(extra="forbid", title="itire configuration"),
            bus=(BusSection | None, None),
            dbc=(Annotated[str, Field(strict=True, min_length=1)] | None, None),
            wheels=(Annotated[list[WheelSection], Field(min_length=1)], ...),
            daq=(DaqConfig | None, None),
            **extra,
        )
    return _FILE_MODEL


def _wheel_checks(i: int, w: WheelSection, contract, base_dir: Path) -> tuple[list[str], WheelConfig | None]:
    """The checks that need the DBC and the file system; (error lines, the wheel or None)."""
    where = f"wheels.{i}"
    errors: list[str] = []
    layout: SensorLayout = layout_of(w.rosettes)
    channels = layout.channels
    if w.node >= contract.max_nodes:
        errors.append(f"{where}.node: must be in 0..{contract.max_nodes - 1}, got {w.node}")
    for key, mapping in (("channels", w.channels), ("bridge_per_channel", w.bridge_per_channel),
                         ("zero.values_ue", w.zero.values_ue)):  # fmt: skip
        for ch in mapping:
            if ch not in channels:
                errors.append(f"{where}.{key}.{ch}: not a channel of the rosettes ({', '.join(channels)})")
    names = [r.name for r in layout.rosettes]
    signals: list[str] = []
    for ch in channels:
        ros, grid = ch.split(".", 1)
        sig = w.channels.get(ch, f"ITIRE_STRAIN_R{names.index(ros) + 1}.{grid.upper()}")
        at = f"{where}.channels.{ch}"
        if not contract.signal_exists(sig):
            errors.append(f"{at}: signal {sig!r} is not in the DBC ({contract.dbc_path})")
        elif sig not in contract.strain_signals:
            known = ", ".join(contract.strain_signals)
            errors.append(f"{at}: signal {sig!r} is not a strain signal ({known})")
        elif sig in signals:
            errors.append(f"{at}: signal {sig!r} is mapped to two channels")
        signals.append(sig)
    bridges: list[BridgeParams] = []
    try:
        base = w.bridge.params()
        for ch in channels:
            if ch in w.bridge_per_channel:
                try:
                    bridges.append(w.bridge_per_channel[ch].params(base))
                except ConfigError as exc:
                    errors.append(f"{where}.bridge_per_channel.{ch}: {exc}")
            else:
                bridges.append(base)
    except ConfigError as exc:
        errors.append(f"{where}.bridge: {exc}")
    tire_path, tire = None, TireParams()
    if w.tire is not None:
        tire_path = (base_dir / w.tire).resolve()
        if not tire_path.is_file():
            errors.append(f"{where}.tire: tire file {str(tire_path)!r} does not exist")
        else:
            try:
                tire = load_tire(tire_path)
            except ItireError as exc:
                errors.extend(f"{where}.tire: {line}" for line in str(exc).splitlines())
    pressure = None
    if w.pressure is not None:
        try:
            from itire.daq.pressure import parse_pressure
        except ImportError:  # pragma: no cover - the live-pressure layer is not in this build
            errors.append(f"{where}.pressure: live pressure is not available in this build")
        else:
            try:
                pressure = parse_pressure(w.pressure, f"{where}.pressure", base_dir)
            except ConfigError as exc:
                errors.extend(str(exc).splitlines())
    if errors:
        return errors, None
    zero_ue = tuple(float(w.zero.values_ue.get(ch, 0.0)) for ch in channels)
    name = w.name or f"w{i + 1}"
    wheel = WheelConfig(
        name, w.node, float(w.sample_rate_hz), layout, channels, tuple(signals),
        tuple(bridges), w.zero.mode, w.zero.samples, zero_ue, tire_path, tire, pressure, spec=w,
        side=w.side or default_side(name),
    )  # fmt: skip
    return [], wheel


def config_errors(data: Any, base_dir: str | Path = ".") -> tuple[list[str], Config | None]:
    """Every error of a parsed configuration (lines without the file name), and the Config if none."""
    from itire.daq.codec import Contract, default_contract

    base_dir = Path(base_dir)
    if not isinstance(data, dict):
        return [f"top level: expected a mapping, got {type(data).__name__}"], None
    errors: list[str] = []
    model = None
    try:
        model = config_model().model_validate(data)
    except ValidationError as exc:
        errors += error_lines(exc)
    except RecursionError:
        return ["nested too deeply"], None
    contract = default_contract()
    dbc_path = None
    dbc = data.get("dbc")
    if isinstance(dbc, str) and dbc:
        dbc_path = (base_dir / dbc).resolve()
        if not dbc_path.is_file():
            errors.append(f"dbc: DBC file {str(dbc_path)!r} does not exist")
            contract = None
        else:
            try:
                contract = Contract(dbc_path)
            except ConfigError as exc:
                errors.append(f"dbc: {exc}")
                contract = None
    wheels: list[WheelConfig | None] = []
    raw_wheels = data.get("wheels") if isinstance(data.get("wheels"), list) else []
    for i, raw in enumerate(raw_wheels):
        try:
            w = WheelSection.model_validate(raw)
        except (ValidationError, RecursionError):
            wheels.append(None)  # reported above
            continue
        if contract is None:
            wheels.append(None)
            continue
        errs, wheel = _wheel_checks(i, w, contract, base_dir)
        errors += errs
        wheels.append(wheel)
    seen_names: dict[str, int] = {}
    seen_nodes: dict[int, str] = {}
    for i, w in enumerate(wheels):
        if w is None:
            continue
        if w.name in seen_names:
            errors.append(f"wheels.{i}.name: duplicate wheel name {w.name!r}")
        elif w.node in seen_nodes:
            errors.append(f"wheels.{i}.node: node {w.node} is already used by wheel {seen_nodes[w.node]!r}")
        seen_names.setdefault(w.name, i)
        seen_nodes.setdefault(w.node, w.name)
    if errors or model is None:
        return errors, None
    daq = model.daq or DaqConfig()
    if daq.recording is not None:
        from dataclasses import replace

        daq = replace(daq, recording=replace(daq.recording, path=(base_dir / daq.recording.path).resolve()))
    bus = BusConfig(MappingProxyType(model.bus.model_dump(exclude_none=True) if model.bus else {}))
    passthrough = {k: MappingProxyType(dict(data.get(k) or {})) for k in SECTIONS}
    return [], Config(bus, tuple(wheels), daq, dbc_path, **passthrough)  # type: ignore[arg-type]


def config_from_dict(data: Any, source: str = "<config>", base_dir: str | Path = ".") -> Config:
    """Validate a parsed configuration mapping. Relative paths resolve against ``base_dir``.

    Raises
    ------
    ConfigError
        Every error at once, one line each: ``source: key.path: message``.
    """
    errors, config = config_errors(data, base_dir)
    if errors:
        raise ConfigError("\n".join(f"{source}: {line}" for line in errors))
    from dataclasses import replace

    return replace(config, source=source)


def load_config(path: str | Path) -> Config:
    """Read and validate a configuration YAML file (relative paths resolve against its folder)."""
    p = Path(path)
    data = load_yaml(p, "the configuration", source=p.name)
    return config_from_dict(data, source=p.name, base_dir=p.parent)


# --------------------------------------------------------------------------- a rosettes file
class RosettesFile(_Section):
    """``itire estimate --rosettes FILE``: the layout of a CSV input's wheel, as in ``wheels[]``."""

    rosettes: Rosettes = Field(description="the rosettes (name, mount angle, lateral_offset_mm, grids)")
    side: Literal["left", "right"] = Field("left", description="side of the car the wheel is on")


@dataclass(frozen=True, slots=True)
class RosetteLayout:
    """A validated rosettes file: the layout and the wheel's side."""

    layout: SensorLayout
    side: str = "left"


def load_rosettes(path: str | Path) -> RosetteLayout:
    """Read a YAML file of ``rosettes:`` entries (and an optional ``side:``) into a layout.

    Every error is one :class:`ConfigError` line naming the file and the key path, e.g.
    ``ros.yaml: rosettes.1.lateral_offset_mm: Input should be less than or equal to 500``.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: no such rosettes file")
    data = load_yaml(p, "the rosettes file", source=str(p))
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping with a 'rosettes:' list, got {type(data).__name__}")
    from itire.schema import validate

    spec = validate(RosettesFile, data, str(p))
    return RosetteLayout(layout_of(spec.rosettes), spec.side)
