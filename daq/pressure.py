"""Live inflation pressure per wheel: any CAN signal of any DBC (a TPMS frame, the team's own) or a constant.

Configuration (per wheel, ``wheels[i].pressure``)::

    pressure: {constant_bar: 1.0}                  # a constant (default: the tire file's p0)
    pressure:                                      # or a CAN signal
      dbc: tpms.dbc                                # DBC file (relative to the config file)
      message: TPMS_FL                             # message name in that DBC
      signal: PRESSURE                             # signal name (its DBC scaling applies)
      unit: bar                                    # unit of the decoded value: bar|mbar|kPa|Pa|psi
      scale: 1.0                                   # extra factor on the decoded value
      absolute: false                              # true: the sensor reports absolute pressure
      offset_bar: 0.0                              # added (the rig calibration's pressure offset)
      stale_s: 10.0                                # older readings fall back to the tire file's p0

Gauge pressure in Pa throughout (``p0`` of the tire file is gauge). The frames are decoded by
:class:`PressureDecoder` on the DAQ worker thread, with the strain frames (never on the CAN
receive thread); :class:`itire.daq.assembler.FrameProcessor` hands it the frames that are not
the node's and stamps each sample block with the wheel's latest pressure and the node's
status-frame temperature.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from itire.errors import ConfigError

ATMOSPHERE_PA = 101_325.0
UNITS_PA = {"bar": 1.0e5, "mbar": 100.0, "kPa": 1.0e3, "Pa": 1.0, "psi": 6894.757293168}
KEYS = ("constant_bar", "dbc", "message", "signal", "unit", "scale", "absolute", "offset_bar", "stale_s")


@dataclass(frozen=True, slots=True)
class PressureConfig:
    """Where a wheel's pressure comes from (see the module docstring). ``constant_pa`` set: a constant."""

    constant_pa: float | None = None
    dbc_path: Path | None = None
    message: str = ""
    signal: str = ""
    unit: str = "bar"
    scale: float = 1.0
    absolute: bool = False
    offset_pa: float = 0.0
    stale_s: float = 10.0

    def to_pa(self, value: float) -> float:
        """A decoded signal value -> gauge pressure, Pa (offset included)."""
        p = float(value) * self.scale * UNITS_PA[self.unit]
        if self.absolute:
            p -= ATMOSPHERE_PA
        return p + self.offset_pa


def parse_pressure(data: Any, where: str, base_dir: Path) -> PressureConfig:
    """Validate a wheel's ``pressure:`` mapping; errors name the key path (``where``)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a mapping ({{constant_bar: X}} or {{dbc, message, signal}})")
    for k in data:
        if k not in KEYS:
            raise ConfigError(f"{where}.{k}: unknown key (expected some of: {', '.join(KEYS)})")

    def num(key: str, default: float, lo: float | None = None) -> float:
        v = data.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ConfigError(f"{where}.{key}: expected a number, got {v!r}")
        if lo is not None and v < lo:
            raise ConfigError(f"{where}.{key}: must be >= {lo}, got {v!r}")
        return float(v)

    offset = num("offset_bar", 0.0) * 1.0e5
    if "constant_bar" in data:
        extra = [k for k in data if k not in ("constant_bar", "offset_bar")]
        if extra:
            raise ConfigError(f"{where}.{extra[0]}: not with constant_bar (a constant or a CAN signal)")
        return PressureConfig(constant_pa=num("constant_bar", 0.0, 0.0) * 1.0e5 + offset)
    for k in ("dbc", "message", "signal"):
        if not isinstance(data.get(k), str) or not data.get(k):
            raise ConfigError(f"{where}.{k}: required (a string) unless constant_bar is given")
    unit = data.get("unit", "bar")
    if unit not in UNITS_PA:
        raise ConfigError(f"{where}.unit: expected one of {', '.join(UNITS_PA)}, got {unit!r}")
    absolute = data.get("absolute", False)
    if not isinstance(absolute, bool):
        raise ConfigError(f"{where}.absolute: expected true or false, got {absolute!r}")
    cfg = PressureConfig(
        None, (base_dir / data["dbc"]).resolve(), data["message"], data["signal"], unit,
        num("scale", 1.0), absolute, offset, num("stale_s", 10.0, 0.0),
    )  # fmt: skip
    _message(cfg, where)  # the DBC, message and signal exist
    return cfg


def _message(cfg: PressureConfig, where: str = "pressure"):
    import cantools

    try:
        db = cantools.database.load_file(str(cfg.dbc_path))
    except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
        raise ConfigError(f"{where}.dbc: cannot load {cfg.dbc_path}: {str(exc).splitlines()[0]}") from None
    try:
        msg = db.get_message_by_name(cfg.message)
    except KeyError:
        raise ConfigError(f"{where}.message: no message {cfg.message!r} in {cfg.dbc_path}") from None
    try:
        msg.get_signal_by_name(cfg.signal)
    except KeyError:
        raise ConfigError(f"{where}.signal: message {cfg.message} has no signal {cfg.signal!r}") from None
    return msg


class PressureDecoder:
    """Decodes the configured pressure frames and keeps each wheel's latest reading (thread-safe).

    Parameters
    ----------
    wheels : ``(wheel name, PressureConfig | None)`` pairs; CAN-signal sources are decoded,
        constants answered directly, None has no reading (the tire file's p0 applies).
    """

    def __init__(self, wheels: Sequence[tuple[str, PressureConfig | None]]) -> None:
        self._cfg = dict(wheels)
        self._by_id: dict[int, list[tuple[str, Any, PressureConfig]]] = {}
        for name, cfg in self._cfg.items():
            if cfg is not None and cfg.constant_pa is None:
                msg = _message(cfg)
                self._by_id.setdefault(int(msg.frame_id), []).append((name, msg, cfg))
        self._latest: dict[str, tuple[float, float]] = {}  # wheel -> (time, Pa)
        self._lock = threading.Lock()
        self.frames = 0
        self.errors = 0

    @property
    def frame_ids(self) -> tuple[int, ...]:
        return tuple(sorted(self._by_id))

    def filters(self) -> list[dict]:
        """python-can filters passing exactly the pressure frames."""
        return [{"can_id": i, "can_mask": 0x1FFFFFFF if i > 0x7FF else 0x7FF, "extended": i > 0x7FF}
                for i in self.frame_ids]  # fmt: skip

    def feed(self, ts: np.ndarray, ids: np.ndarray, data: np.ndarray, lengths: np.ndarray) -> None:
        """Frames the node contract did not know: ``ts`` (N,) s, ``ids`` (N,), ``data`` (N, L) uint8,
        ``lengths`` (N,) bytes. Frames of other IDs are ignored."""
        for k in np.flatnonzero(np.isin(ids, self.frame_ids)) if self._by_id else ():
            for name, msg, cfg in self._by_id[int(ids[k])]:
                try:
                    v = msg.decode(bytes(data[k, : int(lengths[k])]), decode_choices=False)[cfg.signal]
                    p = cfg.to_pa(float(v))
                except Exception:  # noqa: BLE001 - cantools raises several types for a bad payload
                    self.errors += 1
                    continue
                with self._lock:
                    self.frames += 1
                    self._latest[name] = (float(ts[k]), p)

    def pressure_pa(self, wheel: str, now: float) -> float:
        """The wheel's pressure at ``now`` (s, the frames' clock): constant, latest fresh reading, or NaN."""
        cfg = self._cfg.get(wheel)
        if cfg is None:
            return math.nan
        if cfg.constant_pa is not None:
            return cfg.constant_pa
        with self._lock:
            hit = self._latest.get(wheel)
        if hit is None or now - hit[0] > cfg.stale_s:
            return math.nan
        return hit[1]
