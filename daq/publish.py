"""Estimates back onto the bus: two frames per wheel revolution, for the car's dash logger.

The frame (``daq/itire.dbc``, ID ``768 + NodeIdStride * node`` of the wheel, 8 bytes, Intel)
carries the revolution's smoothed (else fused) estimate: ``REVOLUTION`` (index mod 256),
``FLAGS`` (the estimate's quality flags, :data:`itire.records.FLAG_NAMES`), ``FZ`` (N, 0.5 N
per LSB, > 0 load, to 16383 N), ``FX`` (N, 0.5 N per LSB, > 0 traction, +-8191 N), ``SPEED``
(m/s, 0.05 per LSB, to 204 m/s) and the quality field ``FZ_SD`` (the 1-sigma of Fz, N, 1 N per
LSB). A value that is not a finite number, or is out of the signal's range, is sent as the
signal's ``NOT_AVAILABLE`` raw value (``VAL_`` in the DBC), so a dash never shows a clipped
number as if it were measured; ``FZ_SD`` alone saturates (62 means 62 N or more: the dash still
knows the estimate is poor). The 64 bits are full: 8 + 8 + 15 + 15 + 12 + 6.

The lateral part of the estimate goes in a second frame, ``ITIRE_LATERAL`` (ID ``769 +
NodeIdStride * node``, sent right after the first): ``REVOLUTION`` (the same index, pairing the
two), ``FY`` (N, 0.5 N per LSB, > 0 to the left, ISO 8855, +-4095 N), ``MZ`` (N m, 0.02 N m per
LSB, > 0 counter-clockwise seen from above, +-163 N m), ``SLIP_ANGLE`` (rad, 1e-4 rad per LSB,
+-0.4095 rad = +-23.5 deg) and the quality fields ``FY_SD`` (1 N per LSB, saturates at 254 N)
and ``MZ_SD`` (0.5 N m per LSB, saturates at 63 N m); 8 + 14 + 14 + 13 + 8 + 7 = 64 bits. A
second frame rather than a wider ``ITIRE_ESTIMATE``: the first frame's 64 bits are full, a
classical CAN bus has no longer frame, and a dash configured for ``ITIRE_ESTIMATE`` keeps
decoding it unchanged. The ranges cover a Formula Student tire (Fy +-4 kN at 1.5-2 g on ~1.5
kN of load, Mz +-150 N m, alpha +-20 deg); beyond them the value is ``NOT_AVAILABLE``, as above.
Before the lateral fit fills the estimate its fields are NaN and go out as ``NOT_AVAILABLE``.

Configuration (``publish:`` section)::

    publish:
      estimates: false     # true: send ITIRE_ESTIMATE frames on the acquisition bus
      use: smoothed        # smoothed | fused: which estimate of the revolution is sent
      lateral: true        # also send ITIRE_LATERAL (Fy, Mz, slip angle) after each ITIRE_ESTIMATE

:class:`EstimateCodec` encodes (pure) and decodes (for tests and tools);
:class:`EstimatePublisher` sends from the estimation output thread (never the CAN receive
thread) with a zero send timeout: a full transmit queue or a bus error drops the frame and
counts it, it never blocks or stops the logger.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import can
from pydantic import Field
from pydantic import dataclasses as pdc

from itire.errors import ConfigError
from itire.records import Estimate
from itire.schema import SETTINGS, validate

log = logging.getLogger(__name__)

ESTIMATE_MESSAGE = "ITIRE_ESTIMATE"
LATERAL_MESSAGE = "ITIRE_LATERAL"
#: (signal, Estimate attribute, saturates) of each frame's scaled fields
ESTIMATE_FIELDS = (("FZ", "fz_n", False), ("FX", "fx_n", False), ("SPEED", "speed_mps", False),
                   ("FZ_SD", "fz_sd_n", True))  # fmt: skip
LATERAL_FIELDS = (("FY", "fy_n", False), ("MZ", "mz_nm", False), ("SLIP_ANGLE", "slip_angle_rad", False),
                  ("FY_SD", "fy_sd_n", True), ("MZ_SD", "mz_sd_nm", True))  # fmt: skip
USES = ("smoothed", "fused")


@pdc.dataclass(frozen=True, slots=True, config=SETTINGS)
class PublishSettings:
    """The ``publish:`` section (see the module docstring); a new key is one line here."""

    estimates: Annotated[bool, Field(strict=True)] = Field(
        False, description="one ITIRE_ESTIMATE frame per revolution"
    )
    use: Literal["smoothed", "fused"] = Field("smoothed", description="which estimate is sent")
    lateral: Annotated[bool, Field(strict=True)] = Field(
        True, description="also an ITIRE_LATERAL frame (Fy, Mz, slip angle) per revolution"
    )


def parse_publish_settings(raw: Mapping[str, Any] | None, source: str = "") -> PublishSettings:
    """Validate the ``publish:`` mapping; every error names its key path."""
    return validate(PublishSettings, {} if raw is None else dict(raw) if isinstance(raw, Mapping) else raw,
                    source, prefix="publish")  # fmt: skip


@dataclass(frozen=True, slots=True)
class _Field:
    name: str
    scale: float
    lo: int  # raw range of valid values
    hi: int
    na: int  # raw NOT_AVAILABLE value


def _fields(contract, message, names) -> dict[str, _Field]:
    out = {}
    for name in names:
        try:
            sig = message.get_signal_by_name(name)
        except KeyError:
            raise ConfigError(f"{contract.dbc_path}: {message.name} has no signal {name}") from None
        na = [raw for raw, label in (sig.choices or {}).items() if str(label) == "NOT_AVAILABLE"]
        lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
        hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
        na_raw = int(na[0]) if na else (lo if sig.is_signed else hi)
        if na_raw == lo:
            lo += 1
        elif na_raw == hi:
            hi -= 1
        out[name] = _Field(name, float(sig.scale), lo, hi, na_raw)
    return out


class EstimateCodec:
    """Encode/decode ``ITIRE_ESTIMATE`` (and ``ITIRE_LATERAL``) with the DBC of a
    :class:`itire.daq.codec.Contract`.

    ``lateral``: True needs ``ITIRE_LATERAL`` in the DBC, False ignores it, None (default) uses
    it when the DBC has it. Raises ConfigError when the DBC lacks a message it needs (or one of
    its signals).
    """

    def __init__(self, contract, lateral: bool | None = None) -> None:
        try:
            self.message = contract.db.get_message_by_name(ESTIMATE_MESSAGE)
        except KeyError:
            raise ConfigError(
                f"{contract.dbc_path}: publish.estimates needs a {ESTIMATE_MESSAGE} message in the DBC"
            ) from None
        self.lateral_message = None
        if lateral is not False:
            try:
                self.lateral_message = contract.db.get_message_by_name(LATERAL_MESSAGE)
            except KeyError:
                if lateral:
                    raise ConfigError(
                        f"{contract.dbc_path}: publish.lateral needs a {LATERAL_MESSAGE} message in the DBC"
                        " (or publish.lateral: false)"
                    ) from None
        self.node_stride = contract.node_stride
        self.max_nodes = contract.max_nodes
        self.fields = _fields(contract, self.message, [f[0] for f in ESTIMATE_FIELDS])
        self.lateral_fields = (
            {}
            if self.lateral_message is None
            else _fields(contract, self.lateral_message, [f[0] for f in LATERAL_FIELDS])
        )

    def frame_id(self, node: int, message=None) -> int:
        if not 0 <= node < self.max_nodes:
            raise ConfigError(f"node id must be in 0..{self.max_nodes - 1}, got {node!r}")
        return (message or self.message).frame_id + self.node_stride * node

    @staticmethod
    def _raw_of(f: _Field, value: float, saturate: bool = False) -> int:
        if not math.isfinite(value):
            return f.na
        r = round(value / f.scale)
        if saturate and r > f.hi:
            return f.hi
        return r if f.lo <= r <= f.hi else f.na

    def _raw(self, name: str, value: float, saturate: bool = False) -> int:
        return self._raw_of(self.fields[name], value, saturate)

    def encode(self, est: Estimate, node: int) -> tuple[int, bytes]:
        """``(CAN ID, 8 data bytes)`` of one estimate of the wheel on ``node``."""
        raw = {"REVOLUTION": int(est.revolution) % 256, "FLAGS": int(est.flags) & 0xFF}
        for name, attr, sat in ESTIMATE_FIELDS:
            raw[name] = self._raw_of(self.fields[name], getattr(est, attr), sat)
        return self.frame_id(node), bytes(self.message.encode(raw, scaling=False, strict=False))

    def encode_lateral(self, est: Estimate, node: int) -> tuple[int, bytes] | None:
        """``(CAN ID, 8 data bytes)`` of the estimate's ``ITIRE_LATERAL`` frame; None without one."""
        if self.lateral_message is None:
            return None
        raw = {"REVOLUTION": int(est.revolution) % 256}
        for name, attr, sat in LATERAL_FIELDS:
            raw[name] = self._raw_of(self.lateral_fields[name], getattr(est, attr), sat)
        data = self.lateral_message.encode(raw, scaling=False, strict=False)
        return self.frame_id(node, self.lateral_message), bytes(data)

    @staticmethod
    def _decode(message, fields, spec, data: bytes) -> dict[str, float | int]:
        raw = message.decode(bytes(data), decode_choices=False, scaling=False)
        out: dict[str, float | int] = {"revolution": int(raw["REVOLUTION"])}
        if "FLAGS" in raw:
            out["flags"] = int(raw["FLAGS"])
        for name, key, _sat in spec:
            f = fields[name]
            out[key] = math.nan if int(raw[name]) == f.na else int(raw[name]) * f.scale
        return out

    def decode(self, data: bytes) -> dict[str, float | int]:
        """The ``ITIRE_ESTIMATE`` frame's values in SI units (NaN for ``NOT_AVAILABLE``)."""
        return self._decode(self.message, self.fields, ESTIMATE_FIELDS, data)

    def decode_lateral(self, data: bytes) -> dict[str, float | int]:
        """The ``ITIRE_LATERAL`` frame's values in SI units (NaN for ``NOT_AVAILABLE``):
        ``revolution, fy_n, mz_nm, slip_angle_rad, fy_sd_n, mz_sd_nm``."""
        if self.lateral_message is None:
            raise ConfigError(f"the DBC has no {LATERAL_MESSAGE} message")
        return self._decode(self.lateral_message, self.lateral_fields, LATERAL_FIELDS, data)


class EstimatePublisher:
    """Sends one revolution's frames on the current bus (``get_bus()``: the reader's, which may
    be replaced by a reconnect). Thread-safe counters: ``sent``, ``dropped`` (no bus, transmit
    queue full, bus error), ``last_error``."""

    def __init__(
        self, codec: EstimateCodec, nodes: Mapping[str, int], get_bus: Callable[[], can.BusABC | None]
    ) -> None:
        self.codec = codec
        self.nodes = dict(nodes)
        self.get_bus = get_bus
        self.sent = 0  # ITIRE_ESTIMATE frames sent
        self.dropped = 0  # ITIRE_ESTIMATE frames dropped (the revolution's ITIRE_LATERAL is not tried)
        self.lateral_sent = 0  # ITIRE_LATERAL frames sent
        self.lateral_dropped = 0  # ITIRE_LATERAL frames dropped after their ITIRE_ESTIMATE went out
        self.last_error: str | None = None
        self._lock = threading.Lock()

    def publish(self, est: Estimate) -> bool:
        """Send the estimate's ``ITIRE_ESTIMATE`` frame, then (when it went out and the codec has
        one) its ``ITIRE_LATERAL`` frame. True when the first went out."""
        node = self.nodes.get(est.wheel)
        if node is None:
            return False
        ok = self._send(*self.codec.encode(est, node), lateral=False)
        if ok:
            lat = self.codec.encode_lateral(est, node)
            if lat is not None:
                self._send(*lat, lateral=True)
        return ok

    def _send(self, can_id: int, data: bytes, *, lateral: bool) -> bool:
        bus = self.get_bus()
        ok = False
        err = None
        if bus is None:
            err = "no bus"
        else:
            msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=can_id > 0x7FF)
            try:
                bus.send(msg, timeout=0.0)
                ok = True
            except (can.CanError, OSError, ValueError) as exc:
                err = f"{type(exc).__name__}: {exc}"
        first = False
        with self._lock:
            if ok:
                if lateral:
                    self.lateral_sent += 1
                else:
                    self.sent += 1
            else:
                first = self.dropped + self.lateral_dropped == 0
                if lateral:
                    self.lateral_dropped += 1
                else:
                    self.dropped += 1
                self.last_error = err
        if not ok and first:
            log.warning("event=publish_failed frame=0x%X error=%s", can_id, err)
        return ok

    def counters(self) -> dict[str, Any]:
        with self._lock:
            return {
                "sent": self.sent,
                "dropped": self.dropped,
                "lateral_sent": self.lateral_sent,
                "lateral_dropped": self.lateral_dropped,
                "last_error": self.last_error,
            }
