"""Estimates back onto the bus: one ``ITIRE_ESTIMATE`` frame per wheel revolution, for the car's dash logger.

The frame (``daq/itire.dbc``, ID ``768 + NodeIdStride * node`` of the wheel, 8 bytes, Intel)
carries the revolution's smoothed (else fused) estimate: ``REVOLUTION`` (index mod 256),
``FLAGS`` (the estimate's quality flags, :data:`itire.records.FLAG_NAMES`), ``FZ`` (N, 0.5 N
per LSB, > 0 load, to 16383 N), ``FX`` (N, 0.5 N per LSB, > 0 traction, +-8191 N), ``SPEED``
(m/s, 0.05 per LSB, to 204 m/s) and the quality field ``FZ_SD`` (the 1-sigma of Fz, N, 1 N per
LSB). A value that is not a finite number, or is out of the signal's range, is sent as the
signal's ``NOT_AVAILABLE`` raw value (``VAL_`` in the DBC), so a dash never shows a clipped
number as if it were measured; ``FZ_SD`` alone saturates (62 means 62 N or more: the dash still
knows the estimate is poor). The 64 bits are full: 8 + 8 + 15 + 15 + 12 + 6.

Configuration (``publish:`` section)::

    publish:
      estimates: false     # true: send ITIRE_ESTIMATE frames on the acquisition bus
      use: smoothed        # smoothed | fused: which estimate of the revolution is sent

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
USES = ("smoothed", "fused")


@pdc.dataclass(frozen=True, slots=True, config=SETTINGS)
class PublishSettings:
    """The ``publish:`` section (see the module docstring); a new key is one line here."""

    estimates: Annotated[bool, Field(strict=True)] = Field(
        False, description="one ITIRE_ESTIMATE frame per revolution"
    )
    use: Literal["smoothed", "fused"] = Field("smoothed", description="which estimate is sent")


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


class EstimateCodec:
    """Encode/decode ``ITIRE_ESTIMATE`` with the DBC of a :class:`itire.daq.codec.Contract`.

    Raises ConfigError when the DBC has no such message (or lacks one of its signals).
    """

    def __init__(self, contract) -> None:
        try:
            self.message = contract.db.get_message_by_name(ESTIMATE_MESSAGE)
        except KeyError:
            raise ConfigError(
                f"{contract.dbc_path}: publish.estimates needs a {ESTIMATE_MESSAGE} message in the DBC"
            ) from None
        self.node_stride = contract.node_stride
        self.max_nodes = contract.max_nodes
        self.fields = {}
        for name in ("FZ", "FX", "SPEED", "FZ_SD"):
            try:
                sig = self.message.get_signal_by_name(name)
            except KeyError:
                raise ConfigError(f"{contract.dbc_path}: {ESTIMATE_MESSAGE} has no signal {name}") from None
            na = [raw for raw, label in (sig.choices or {}).items() if str(label) == "NOT_AVAILABLE"]
            lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
            hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
            na_raw = int(na[0]) if na else (lo if sig.is_signed else hi)
            if na_raw == lo:
                lo += 1
            elif na_raw == hi:
                hi -= 1
            self.fields[name] = _Field(name, float(sig.scale), lo, hi, na_raw)

    def frame_id(self, node: int) -> int:
        if not 0 <= node < self.max_nodes:
            raise ConfigError(f"node id must be in 0..{self.max_nodes - 1}, got {node!r}")
        return self.message.frame_id + self.node_stride * node

    def _raw(self, name: str, value: float, saturate: bool = False) -> int:
        f = self.fields[name]
        if not math.isfinite(value):
            return f.na
        r = round(value / f.scale)
        if saturate and r > f.hi:
            return f.hi
        return r if f.lo <= r <= f.hi else f.na

    def encode(self, est: Estimate, node: int) -> tuple[int, bytes]:
        """``(CAN ID, 8 data bytes)`` of one estimate of the wheel on ``node``."""
        raw = {
            "REVOLUTION": int(est.revolution) % 256,
            "FLAGS": int(est.flags) & 0xFF,
            "FZ": self._raw("FZ", est.fz_n),
            "FX": self._raw("FX", est.fx_n),
            "SPEED": self._raw("SPEED", est.speed_mps),
            "FZ_SD": self._raw("FZ_SD", est.fz_sd_n, saturate=True),
        }
        return self.frame_id(node), bytes(self.message.encode(raw, scaling=False, strict=False))

    def decode(self, data: bytes) -> dict[str, float | int]:
        """The frame's values in SI units (NaN for ``NOT_AVAILABLE``)."""
        raw = self.message.decode(bytes(data), decode_choices=False, scaling=False)
        out: dict[str, float | int] = {"revolution": int(raw["REVOLUTION"]), "flags": int(raw["FLAGS"])}
        for name, key in (("FZ", "fz_n"), ("FX", "fx_n"), ("SPEED", "speed_mps"), ("FZ_SD", "fz_sd_n")):
            f = self.fields[name]
            out[key] = math.nan if int(raw[name]) == f.na else int(raw[name]) * f.scale
        return out


class EstimatePublisher:
    """Sends one frame per revolution on the current bus (``get_bus()``: the reader's, which may
    be replaced by a reconnect). Thread-safe counters: ``sent``, ``dropped`` (no bus, transmit
    queue full, bus error), ``last_error``."""

    def __init__(
        self, codec: EstimateCodec, nodes: Mapping[str, int], get_bus: Callable[[], can.BusABC | None]
    ) -> None:
        self.codec = codec
        self.nodes = dict(nodes)
        self.get_bus = get_bus
        self.sent = 0
        self.dropped = 0
        self.last_error: str | None = None
        self._lock = threading.Lock()

    def publish(self, est: Estimate) -> bool:
        node = self.nodes.get(est.wheel)
        if node is None:
            return False
        can_id, data = self.codec.encode(est, node)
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
        with self._lock:
            if ok:
                self.sent += 1
            else:
                first = self.dropped == 0
                self.dropped += 1
                self.last_error = err
        if not ok and first:
            log.warning("event=publish_failed frame=0x%X error=%s", can_id, err)
        return ok

    def counters(self) -> dict[str, Any]:
        with self._lock:
            return {"sent": self.sent, "dropped": self.dropped, "last_error": self.last_error}
