"""The itire configuration: one YAML file validated at start-up into frozen settings.

Sections (all documented with their defaults in ``examples/itire.yaml``):

``bus``
    keyword arguments passed straight to ``can.Bus(**bus)`` (``interface``, ``channel``,
    ``bitrate``, ``fd``, ``data_bitrate``, ... as python-can documents them). Keys that are
    not given are not invented: python-can then applies its own ``can.ini`` / ``CAN_*``
    environment configuration. Common keys are type-checked.
``dbc``
    path of the node's DBC (relative to the config file); default the packaged ``daq/itire.dbc``.
``wheels``
    list of instrumented wheels: ``name``, ``node`` (node id in the CAN ID), ``sample_rate_hz``,
    ``tire`` (tire file, relative to the config file), ``rosettes`` (name + mount angle),
    ``channels`` (channel ``<rosette>.<grid>`` -> DBC signal ``MESSAGE.SIGNAL``; default:
    the k-th rosette's grids on ``ITIRE_STRAIN_R<k>``), ``bridge`` (default bridge
    parameters, :class:`itire.daq.bridge.BridgeParams` fields), ``bridge_per_channel`` (overrides per
    channel), ``zero`` (``mode: none | config | startup``, ``samples``, ``values_ue``).
``daq``
    reader settings (queue size, batch size, reorder window, silence timeout, reconnect
    backoff) and ``recording`` (``path``, ``format`` blf/asc/log/mf4, ``max_bytes`` rotation).
``storage``, ``alerts``, ``estimator``, ``publish``
    mappings passed through unvalidated here (their own layers validate them; ``publish``:
    :mod:`itire.daq.publish`).

Every error is a :class:`~itire.errors.ConfigError` naming the file and key path, e.g.
``itire.yaml: bus.bitrate: expected an integer, got 'fast'``. A channel mapped to a signal
that is not in the DBC is a start-up error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import MappingProxyType
from typing import Any

import yaml

from itire.daq.bridge import BridgeParams
from itire.errors import ConfigError, ItireError
from itire.layout import GRIDS, Rosette, SensorLayout
from itire.tire import TireParams, load_tire

RECORDING_FORMATS = ("blf", "asc", "log", "mf4")
ZERO_MODES = ("none", "config", "startup")

# python-can keys we type-check (everything else is passed through untouched)
_BUS_TYPES: dict[str, tuple[type, ...]] = {
    "interface": (str,),
    "channel": (str, int),
    "bitrate": (int,),
    "data_bitrate": (int,),
    "fd": (bool,),
    "receive_own_messages": (bool,),
    "preserve_timestamps": (bool,),
}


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

    @property
    def sample_period_s(self) -> float:
        return 1.0 / self.sample_rate_hz


@dataclass(frozen=True, slots=True)
class RecordingConfig:
    path: Path
    format: str = "blf"
    max_bytes: int = 0  # 0: no rotation


@dataclass(frozen=True, slots=True)
class DaqConfig:
    queue_size: int = 200_000
    batch_size: int = 8192
    reorder_window: int = 32  # samples
    silence_timeout_s: float = 1.0
    reconnect_initial_s: float = 0.05
    reconnect_max_s: float = 5.0
    output_queue_size: int = 1024
    batch_interval_s: float = 0.05  # the worker lets a batch gather this long (latency vs CPU per frame)
    socket_rcvbuf_bytes: int = 8 << 20  # kernel receive buffer asked for on socket buses (0: leave it)
    recording: RecordingConfig | None = None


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


# --------------------------------------------------------------------------- helpers
def _fail(where: str, msg: str) -> ConfigError:
    return ConfigError(f"{where}: {msg}")


def _map(value: Any, where: str) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise _fail(where, f"expected a mapping, got {type(value).__name__} {value!r}")
    for k in value:
        if not isinstance(k, str):
            raise _fail(where, f"keys must be strings, got {k!r}")
    return value


def _unknown(data: dict, known: set[str], where: str) -> None:
    extra = sorted(set(data) - known)
    if extra:
        raise _fail(
            f"{where}.{extra[0]}" if where else extra[0],
            f"unknown key (expected one of {', '.join(sorted(known))})",
        )


def _int(value: Any, where: str, lo: int | None = None, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _fail(where, f"expected an integer, got {value!r}")
    if lo is not None and value < lo or hi is not None and value > hi:
        rng = f">= {lo}" if hi is None else f"in {lo}..{hi}"
        raise _fail(where, f"must be {rng}, got {value!r}")
    return value


def _num(value: Any, where: str, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _fail(where, f"expected a finite number, got {value!r}")
    if positive and value <= 0:
        raise _fail(where, f"must be > 0, got {value!r}")
    if nonneg and value < 0:
        raise _fail(where, f"must be >= 0, got {value!r}")
    return float(value)


def _key(where: str, k: str) -> str:
    return f"{where}.{k}" if where else k


# --------------------------------------------------------------------------- sections
def _bus(data: Any, where: str) -> BusConfig:
    data = _map(data, where)
    for k, types in _BUS_TYPES.items():
        if k in data and data[k] is not None:
            v = data[k]
            if bool not in types and isinstance(v, bool) or not isinstance(v, types):
                want = {int: "an integer", str: "a string", bool: "true or false"}[types[0]]
                if types == (str, int):
                    want = "a string or an integer"
                raise _fail(_key(where, k), f"expected {want}, got {v!r}")
            if k in ("bitrate", "data_bitrate") and v <= 0:
                raise _fail(_key(where, k), f"must be > 0, got {v!r}")
    return BusConfig(MappingProxyType({k: v for k, v in data.items() if v is not None}))


def _bridge(data: Any, where: str, base: BridgeParams) -> BridgeParams:
    data = _map(data, where)
    names = {f.name for f in fields(BridgeParams)}
    _unknown(data, names, where)
    values = {n: getattr(base, n) for n in names}
    for k, v in data.items():
        values[k] = _int(v, _key(where, k), 2, 32) if k == "adc_bits" else _num(v, _key(where, k))
    try:
        return BridgeParams(**values)
    except ConfigError as exc:
        raise _fail(where, str(exc)) from None


def _rosettes(data: Any, where: str) -> SensorLayout:
    if not isinstance(data, list) or not data:
        raise _fail(where, "expected a non-empty list of rosettes")
    out, seen = [], set()
    for i, item in enumerate(data):
        w = f"{where}[{i}]"
        item = _map(item, w)
        _unknown(item, {"name", "mount_angle_deg", "mount_angle_rad", "grids"}, w)
        name = item.get("name")
        if not isinstance(name, str) or not name or "." in name:
            raise _fail(f"{w}.name", f"expected a rosette name without '.', got {name!r}")
        if name in seen:
            raise _fail(f"{w}.name", f"duplicate rosette {name!r}")
        seen.add(name)
        if "mount_angle_deg" in item and "mount_angle_rad" in item:
            raise _fail(w, "give one of mount_angle_deg or mount_angle_rad")
        if "mount_angle_deg" in item:
            ang = math.radians(_num(item["mount_angle_deg"], f"{w}.mount_angle_deg"))
        else:
            ang = _num(item.get("mount_angle_rad", 0.0), f"{w}.mount_angle_rad")
        grids = item.get("grids", list(GRIDS))
        if (
            not isinstance(grids, list)
            or not grids
            or any(g not in GRIDS for g in grids)
            or len(set(grids)) != len(grids)
        ):
            raise _fail(f"{w}.grids", f"expected a list of distinct {', '.join(GRIDS)}, got {grids!r}")
        out.append(Rosette(name, ang, tuple(grids)))
    return SensorLayout(tuple(out))


_WHEEL_KEYS = {
    "name",
    "node",
    "sample_rate_hz",
    "tire",
    "rosettes",
    "channels",
    "bridge",
    "bridge_per_channel",
    "zero",
    "pressure",
}
_DEFAULT_ROSETTES = [
    {"name": "r1", "mount_angle_deg": 0.0},
    {"name": "r2", "mount_angle_deg": 0.0},
    {"name": "r3", "mount_angle_deg": 123.75},
]


def _wheel(data: Any, where: str, base_dir: Path, contract, default_name: str) -> WheelConfig:
    data = _map(data, where)
    _unknown(data, _WHEEL_KEYS, where)
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise _fail(f"{where}.name", f"expected a non-empty string, got {name!r}")
    node = _int(data.get("node", 0), f"{where}.node", 0, contract.max_nodes - 1)
    rate = _num(data.get("sample_rate_hz", 1000.0), f"{where}.sample_rate_hz", positive=True)
    layout = _rosettes(data.get("rosettes", _DEFAULT_ROSETTES), f"{where}.rosettes")
    channels = layout.channels
    # channel -> DBC signal
    cmap = _map(data.get("channels"), f"{where}.channels")
    for ch in cmap:
        if ch not in channels:
            raise _fail(f"{where}.channels.{ch}", f"not a channel of the rosettes ({', '.join(channels)})")
    signals = []
    for ch in channels:
        ros, grid = ch.split(".", 1)
        k = [r.name for r in layout.rosettes].index(ros)
        default = f"ITIRE_STRAIN_R{k + 1}.{grid.upper()}"
        sig = cmap.get(ch, default)
        w = f"{where}.channels.{ch}"
        if not isinstance(sig, str):
            raise _fail(w, f"expected a DBC signal 'MESSAGE.SIGNAL', got {sig!r}")
        if not contract.signal_exists(sig):
            raise _fail(w, f"signal {sig!r} is not in the DBC ({contract.dbc_path})")
        if sig not in contract.strain_signals:
            raise _fail(w, f"signal {sig!r} is not a strain signal ({', '.join(contract.strain_signals)})")
        if sig in signals:
            raise _fail(w, f"signal {sig!r} is mapped to two channels")
        signals.append(sig)
    base = _bridge(data.get("bridge"), f"{where}.bridge", BridgeParams())
    per = _map(data.get("bridge_per_channel"), f"{where}.bridge_per_channel")
    for ch in per:
        if ch not in channels:
            raise _fail(f"{where}.bridge_per_channel.{ch}", f"not a channel ({', '.join(channels)})")
    bridges = tuple(
        _bridge(per[ch], f"{where}.bridge_per_channel.{ch}", base) if ch in per else base for ch in channels
    )
    zero = _map(data.get("zero"), f"{where}.zero")
    _unknown(zero, {"mode", "samples", "values_ue"}, f"{where}.zero")
    mode = zero.get("mode", "none")
    if mode not in ZERO_MODES:
        raise _fail(f"{where}.zero.mode", f"expected one of {', '.join(ZERO_MODES)}, got {mode!r}")
    samples = _int(zero.get("samples", 500), f"{where}.zero.samples", 1)
    vals = _map(zero.get("values_ue"), f"{where}.zero.values_ue")
    for ch in vals:
        if ch not in channels:
            raise _fail(f"{where}.zero.values_ue.{ch}", f"not a channel ({', '.join(channels)})")
    zero_ue = tuple(_num(vals.get(ch, 0.0), f"{where}.zero.values_ue.{ch}") for ch in channels)
    tire_path = None
    tire = TireParams()
    if data.get("tire") is not None:
        t = data["tire"]
        if not isinstance(t, str):
            raise _fail(f"{where}.tire", f"expected a tire-file path, got {t!r}")
        tire_path = (base_dir / t).resolve()
        if not tire_path.is_file():
            raise _fail(f"{where}.tire", f"tire file {str(tire_path)!r} does not exist")
        try:
            tire = load_tire(tire_path)
        except ItireError as exc:
            raise _fail(f"{where}.tire", str(exc)) from None
    pressure = None
    if data.get("pressure") is not None:
        from itire.daq.pressure import parse_pressure

        pressure = parse_pressure(data["pressure"], f"{where}.pressure", base_dir)
    return WheelConfig(name, node, rate, layout, channels, tuple(signals), bridges, mode, samples, zero_ue,
                       tire_path, tire, pressure)  # fmt: skip


def _daq(data: Any, where: str, base_dir: Path) -> DaqConfig:
    data = _map(data, where)
    known = {f.name for f in fields(DaqConfig)}
    _unknown(data, known, where)
    d = DaqConfig()
    kw: dict[str, Any] = {}
    for k in ("queue_size", "batch_size", "reorder_window", "output_queue_size"):
        if k in data:
            kw[k] = _int(data[k], _key(where, k), 1)
    if "socket_rcvbuf_bytes" in data:
        kw["socket_rcvbuf_bytes"] = _int(data["socket_rcvbuf_bytes"], _key(where, "socket_rcvbuf_bytes"), 0)
    for k in ("silence_timeout_s", "reconnect_initial_s", "reconnect_max_s"):
        if k in data:
            kw[k] = _num(data[k], _key(where, k), positive=True)
    if "batch_interval_s" in data:
        kw["batch_interval_s"] = _num(data["batch_interval_s"], _key(where, "batch_interval_s"), nonneg=True)
    rec = data.get("recording")
    if rec is not None:
        w = _key(where, "recording")
        rec = _map(rec, w)
        _unknown(rec, {"path", "format", "max_bytes"}, w)
        if not isinstance(rec.get("path"), str) or not rec["path"]:
            raise _fail(f"{w}.path", f"expected a file path, got {rec.get('path')!r}")
        fmt = rec.get("format", Path(rec["path"]).suffix.lstrip(".").lower() or "blf")
        if fmt not in RECORDING_FORMATS:
            raise _fail(f"{w}.format", f"expected one of {', '.join(RECORDING_FORMATS)}, got {fmt!r}")
        max_bytes = _int(rec.get("max_bytes", 0), f"{w}.max_bytes", 0)
        kw["recording"] = RecordingConfig((base_dir / rec["path"]).resolve(), fmt, max_bytes)
    out = DaqConfig(**{**{f.name: getattr(d, f.name) for f in fields(DaqConfig)}, **kw})
    if out.reconnect_max_s < out.reconnect_initial_s:
        raise _fail(_key(where, "reconnect_max_s"), "must be >= reconnect_initial_s")
    return out


_TOP_KEYS = {"bus", "dbc", "wheels", "daq", "storage", "alerts", "estimator", "publish"}


def config_from_dict(data: Any, source: str = "<config>", base_dir: str | Path = ".") -> Config:
    """Validate a parsed configuration mapping. Relative paths resolve against ``base_dir``."""
    from itire.daq.codec import Contract, default_contract

    base_dir = Path(base_dir)
    try:
        data = _map(data, "")
    except ConfigError as exc:
        raise ConfigError(f"{source}: top level: {str(exc).lstrip(': ')}") from None
    try:
        _unknown(data, _TOP_KEYS, "")
        bus = _bus(data.get("bus"), "bus")
        dbc_path = None
        if data.get("dbc") is not None:
            if not isinstance(data["dbc"], str):
                raise _fail("dbc", f"expected a DBC file path, got {data['dbc']!r}")
            dbc_path = (base_dir / data["dbc"]).resolve()
            if not dbc_path.is_file():
                raise _fail("dbc", f"DBC file {str(dbc_path)!r} does not exist")
            try:
                contract = Contract(dbc_path)
            except ConfigError as exc:
                raise _fail("dbc", str(exc)) from None
        else:
            contract = default_contract()
        wl = data.get("wheels")
        if not isinstance(wl, list) or not wl:
            raise _fail("wheels", f"expected a non-empty list of wheels, got {wl!r}")
        wheels = tuple(_wheel(w, f"wheels[{i}]", base_dir, contract, f"w{i + 1}") for i, w in enumerate(wl))
        names = [w.name for w in wheels]
        nodes = [w.node for w in wheels]
        for i, w in enumerate(wheels):
            if names.index(w.name) != i:
                raise _fail(f"wheels[{i}].name", f"duplicate wheel name {w.name!r}")
            if nodes.index(w.node) != i:
                raise _fail(
                    f"wheels[{i}].node",
                    f"node {w.node} is already used by wheel {names[nodes.index(w.node)]!r}",
                )
        daq = _daq(data.get("daq"), "daq", base_dir)
        passthrough = {
            k: MappingProxyType(dict(_map(data.get(k), k)))
            for k in ("storage", "alerts", "estimator", "publish")
        }
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return Config(bus, wheels, daq, dbc_path, source=source, **passthrough)


def load_config(path: str | Path) -> Config:
    """Read and validate a configuration YAML file (relative paths resolve against its folder)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the configuration: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        raise ConfigError(f"{p}: not valid YAML{at}") from None
    return config_from_dict(data, source=p.name, base_dir=p.parent)
