"""The logger service: DAQ -> segmentation -> estimation -> fusion -> smoothing -> alerts -> storage.

:class:`LoggerService` wires the layers for one to four wheels, with every part injected (a
``can.BusABC`` or a bus factory, the validated :class:`~itire.config.Config`, the database
target, the clocks, the sd_notify :class:`~itire.service.notify.Notifier`).

Threads
    * ``itire-daq-rx`` / ``itire-daq-worker`` (:class:`itire.daq.reader.Reader`): receive and decode.
      The reader's worker hands each :class:`~itire.records.SampleBlock` and
      :class:`~itire.records.DaqEvent` to :meth:`LoggerService._on_block` / ``_on_event``,
      which only enqueue into a bounded queue (``estimation_queue`` items; when full the item
      is dropped and counted, and the wheel's next block is marked ``gap_before`` so the
      segmenter never joins samples across the hole).
      With the estimator in child processes (``workers >= 1``) the DAQ worker instead collects a
      batch's blocks and events and, at the batch's end (the reader's ``on_batch_end``), writes
      them down the children's pipes itself, one message a child, when that cannot block (every
      pipe has room for its message: :meth:`~itire.service.estimation.ProcessBackend.try_send_many`)
      and nothing is queued before them; otherwise the batch goes into the queue, in order, under
      the rule above (``ServiceOptions.direct_send: False``: always the queue).
    * ``itire-estimation``: forwards the queued blocks and events, in order, to the estimation
      backend: by default a child process (``itire-estimator``, ``estimator.workers: 1``, so the
      FRTM fits run on another core than CAN reception, without the GIL; ``workers: N`` shares the
      wheels out over N children, ``itire-estimator-<k>``) holding the
      :class:`~itire.service.estimation.EstimationStage` (segmenter, FRTM-fit per channel,
      fusion, Kalman); its outputs come back in order on ``itire-estimation-out``, the only
      feeder of the :class:`itire.health.AlertEngine` and of the
      :class:`itire.storage.writer.StorageWriter` (its own thread, one transaction per batch). With
      ``workers: 0`` the stage runs in ``itire-estimation`` itself. The child ignores
      SIGTERM/SIGINT (the service stops it with a final flush); its death is a thread failure.
    * the main thread (:meth:`run`): every ``tick_s`` it checks that every thread is alive,
      pings the systemd watchdog (``WATCHDOG=1`` at half of ``$WATCHDOG_USEC``) and publishes
      the status file (:mod:`itire.service.status`) and ``STATUS=``. When a thread has died it
      stops pinging, logs the failure, tears down what it can (the session is marked
      ``aborted``) and returns exit code 1, so systemd restarts the service.

Life cycle
    :meth:`start`: check the configured names against the database's column widths (a
    :class:`~itire.errors.ConfigError` before anything is written), open the database (schema
    upgraded), mark sessions of this source left ``open`` by a killed predecessor as
    ``aborted``, open a new session, start the writer, the estimation worker and the reader
    (the bus is opened here), then ``READY=1``. A start that fails on the way (the bus cannot
    be opened, the estimator does not start) tears down what it started and removes its
    session again when nothing was committed into it, so a crash loop under systemd does not
    leave an aborted session per restart.
    :meth:`run` until the stop event (SIGTERM/SIGINT via :meth:`install_signal_handlers`);
    :meth:`stop`: ``STOPPING=1``, stop acquiring (the reader flushes its pending samples),
    estimate what is complete (segmenter flush), evaluate the last alerts, flush the writer,
    close the session. After SIGKILL the database holds whole batches only (one transaction
    each) and the next start opens a new session.

Bounded stop
    The whole stop (every teardown step together) fits ``stop_timeout_s`` (30 s by default,
    ``$ITIRE_STOP_TIMEOUT_S`` overrides it; the unit's ``TimeoutStopSec`` is 45 s): each step
    gets what is left of one deadline, the estimator child is terminated and then killed when
    it does not exit in time, a writer that cannot reach its database gives up (and says how
    many rows it lost), and the session is marked ``closed`` (or ``aborted``) with retries
    until the deadline. A stop that could not store everything exits 1. An exception in the
    main loop itself is a failure (exit 1), never a hang: SIGTERM always works.

Full disk
    A status file that cannot be written (``ENOSPC``, read-only) is logged once per episode and
    retried every interval; the logger goes on. A full database is the writer's business (it
    buffers, retries and raises the ``storage`` alert).

Test hooks: ``ITIRE_FAULT`` (off by default) injects a dead worker, a hung main loop or a
wall-clock step for the fault campaign; :mod:`itire.service.faults` parses it.

Secrets: the database URL and the configuration are rendered through :mod:`itire.redact`
everywhere they leave the process (session row, status file, log lines, errors).

Logging: one line per event to stdout, never per frame (:mod:`itire.service.logs`).
"""

from __future__ import annotations

import logging
import math
import os
import queue
import signal
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

from pydantic import Field
from pydantic import dataclasses as pdc

from itire import __version__
from itire.errors import ConfigError, DaqError
from itire.records import Alert, DaqEvent, SampleBlock
from itire.redact import redact_mapping, redact_url
from itire.schema import SETTINGS, Num, PosInt, validate
from itire.service.estimation import InlineBackend, ProcessBackend, RevolutionResult, parse_estimator_settings
from itire.service.faults import REAL_TIME, parse_faults, step_wall_clock
from itire.service.logs import log_event
from itire.service.logs import one_line as _one_line
from itire.service.notify import Notifier, watchdog_interval
from itire.service.status import STATUS_VERSION, default_status_path, write_status

if TYPE_CHECKING:
    from itire.daq.publish import EstimatePublisher

log = logging.getLogger("itire.service")

_STOP = object()
#: DAQ events after which a wheel's incomplete revolutions are emitted at once (they cannot complete)
FLUSH_EVENTS = ("silent", "gap", "node_restart", "node_stall")


# --------------------------------------------------------------------------- settings
@pdc.dataclass(frozen=True, slots=True, config=SETTINGS)
class StorageSettings:
    """The ``storage:`` section: ``database`` (path or URL), writer ``batch_size``, ``capacity``,
    ``flush_interval_s`` (the longest time a row waits before its commit), ``raw_strain``.
    A new key is one line here."""

    database: Annotated[str, Field(strict=True, min_length=1)] | None = Field(
        None, description="SQLite file (relative to the configuration) or SQLAlchemy URL"
    )
    batch_size: PosInt = Field(2000, description="rows per writer transaction (at most)")
    capacity: PosInt = Field(200_000, description="rows the writer buffers while the database is away")
    flush_interval_s: Annotated[Num, Field(gt=0, le=60)] = Field(0.02, description="longest commit wait")
    raw_strain: Annotated[bool, Field(strict=True)] = Field(False, description="store revolutions' strain")


def parse_storage_settings(raw, source: str = "", base_dir: Path | None = None) -> StorageSettings:
    """Validate the ``storage:`` mapping (every error with its key path); relative paths resolve
    against ``base_dir``."""
    raw = {} if raw is None else dict(raw) if isinstance(raw, Mapping) else raw
    s = validate(StorageSettings, raw, source, prefix="storage")
    db = s.database
    if db is not None and "://" not in db and base_dir is not None and not Path(db).is_absolute():
        s = replace(s, database=str((base_dir / db).resolve()))
    return s


def alert_config_for(config):
    """The validated alert rules of ``config``."""
    from itire.health import parse_alert_config

    return parse_alert_config(dict(config.alerts), source=config.source)


@dataclass(frozen=True, slots=True)
class ServiceOptions:
    """Knobs of the service loop (tests shrink them)."""

    status_path: Path | None = None  # None: default_status_path(database)
    status_interval_s: float = 1.0
    tick_s: float = 0.1
    estimation_queue: int = 4096
    stop_timeout_s: float = 30.0  # the whole stop, every step together (< TimeoutStopSec)
    recv_timeout_s: float = 0.05
    fault: str | None = None  # see the module docstring (ITIRE_FAULT)
    direct_send: bool = True  # estimator processes: the DAQ worker sends each batch down their pipes itself


def describe_bus(config) -> str:
    kw = config.bus.kwargs
    return f"{kw.get('interface', 'default')}:{kw.get('channel', '')}"


# --------------------------------------------------------------------------- session helpers
def abort_stale_sessions(engine, source: str, now: float) -> list[int]:
    """Mark live sessions of ``source`` still ``open`` (their process died) as ``aborted``.

    ``ended_s`` is the time of their last committed batch (or their start). Returns their ids.
    """
    from sqlalchemy import func, select, update

    from itire.storage import models as m

    with engine.begin() as conn:
        ids = list(
            conn.execute(
                select(m.Session.id).where(
                    (m.Session.status == "open")
                    & (m.Session.source_kind == "live")
                    & (m.Session.source == source)
                )
            ).scalars()
        )
        for sid in ids:
            last = conn.execute(
                select(func.max(m.WriteBatch.committed_s)).where(m.WriteBatch.session_id == sid)
            ).scalar()
            started = conn.execute(select(m.Session.started_s).where(m.Session.id == sid)).scalar()
            conn.execute(
                update(m.Session)
                .where(m.Session.id == sid)
                .values(status="aborted", ended_s=float(last if last is not None else started or now))
            )
    return ids


def check_name_lengths(config, wheels: dict[str, dict[str, Any]], source: str = "") -> None:
    """A :class:`ConfigError` naming every wheel/channel name too long for the database's columns."""
    from itire.storage.api import name_width_problems

    problems = name_width_problems({name: info.get("channels", ()) for name, info in wheels.items()})
    if problems:
        raise ConfigError(f"{config.source}: wheels: " + "; ".join(problems))


class _WheelStatus:
    __slots__ = ("revolutions", "last", "frames_prev", "revs_prev", "fps", "rps")

    def __init__(self) -> None:
        self.revolutions = 0
        self.last: dict[str, Any] | None = None
        self.frames_prev = 0
        self.revs_prev = 0
        self.fps = 0.0
        self.rps = 0.0


def _commands(items) -> list[tuple[str, object]]:
    """The estimation backend's commands for queued blocks and events, in order."""
    cmds: list[tuple[str, object]] = []
    for item in items:
        if isinstance(item, SampleBlock):
            cmds.append(("block", item))
        elif isinstance(item, DaqEvent):
            if item.wheel is not None and item.kind in FLUSH_EVENTS:
                cmds.append(("flush_pending", item.wheel))  # what came before the gap, first
            cmds.append(("event", item))
    return cmds


# --------------------------------------------------------------------------- the service
class LoggerService:
    """The live pipeline (see the module docstring).

    Parameters
    ----------
    config : :class:`itire.config.Config`.
    database : SQLite path or SQLAlchemy URL (default: ``storage.database`` of the config).
    bus : an open ``can.BusABC`` (the caller owns it), or None with ``bus_factory``.
    bus_factory : callable returning a new bus (first bus and reconnects; the reader owns those).
    clock : epoch-seconds clock (session and status times).
    monotonic : monotonic clock of the loop (ticks, watchdog, rates).
    notifier : sd_notify sender (default from ``$NOTIFY_SOCKET``).
    options : :class:`ServiceOptions`.
    """

    def __init__(
        self,
        config,
        database: str | Path | None = None,
        *,
        bus=None,
        bus_factory: Callable[[], Any] | None = None,
        clock: Callable[[], float] = time.time,
        monotonic: Callable[[], float] = time.monotonic,
        notifier: Notifier | None = None,
        options: ServiceOptions | None = None,
        source: str | None = None,
    ) -> None:
        if bus is None and bus_factory is None:
            raise ValueError("LoggerService needs a bus or a bus_factory")
        if not 1 <= len(config.wheels) <= 4:
            n = len(config.wheels)
            raise ConfigError(f"{config.source}: wheels: the logger handles 1 to 4 wheels, got {n}")
        self.config = config
        base = Path(config.source).parent if config.source and config.source != "<config>" else None
        self.storage_settings = parse_storage_settings(config.storage, config.source, base)
        self.estimator_settings = parse_estimator_settings(config.estimator, config.source)
        from itire.daq.publish import EstimateCodec, EstimatePublisher, parse_publish_settings

        self.publish_settings = parse_publish_settings(config.publish, config.source)
        self.publisher: EstimatePublisher | None = None
        if self.publish_settings.estimates:
            # ConfigError when the DBC lacks ITIRE_ESTIMATE (or ITIRE_LATERAL with publish.lateral)
            codec = EstimateCodec(config.contract(), lateral=self.publish_settings.lateral)
            nodes = {w.name: w.node for w in config.wheels}
            self.publisher = EstimatePublisher(codec, nodes, lambda: self.reader.bus if self.reader else None)
        self.alert_config = alert_config_for(config)
        db = database if database is not None else self.storage_settings.database
        if db is None:
            raise ConfigError(f"{config.source}: storage.database: no database given (use --db PATH|URL)")
        self.database = str(db)
        self.bus = bus
        self.bus_factory = bus_factory
        self.clock = clock
        self.monotonic = monotonic
        self.notifier = notifier if notifier is not None else Notifier()
        self.options = options or ServiceOptions()
        env_stop = os.environ.get("ITIRE_STOP_TIMEOUT_S")
        if env_stop:
            try:
                self.options = replace(self.options, stop_timeout_s=float(env_stop))
            except ValueError:
                raise ConfigError(f"ITIRE_STOP_TIMEOUT_S: expected seconds, got {env_stop!r}") from None
        self.source = source or describe_bus(config)
        self.status_path = self.options.status_path or default_status_path(self.database)
        self.fault = self.options.fault if self.options.fault is not None else os.environ.get("ITIRE_FAULT")
        self.faults = parse_faults(self.fault)

        self.engine = None
        self.session_id: int | None = None
        self.writer = None
        self.reader = None
        self.backend: InlineBackend | ProcessBackend | None = None
        self.alerts = None
        self.stop_event = threading.Event()
        self.signals: list[int] = []  # appended by the signal handler (no lock: see install_signal_handlers)
        self._signals_seen = 0
        self.failed = threading.Event()
        self.failure: str | None = None
        self.exit_code: int | None = None
        self._queue: queue.Queue = queue.Queue(maxsize=self.options.estimation_queue)
        self._stopping = False
        self._gap_pending: set[str] = set()
        # the direct send (estimator processes): the DAQ batch being collected, and how many items
        # the queue holds or the forwarding thread is sending (a batch goes direct only at 0: order)
        self._direct = False
        self._batch: list = []
        self._queued = 0
        self._batch_lock = threading.Lock()  # _batch, _queued
        self._batch_end_lock = threading.Lock()  # one _on_batch_end at a time (the DAQ worker, the stop)
        self._lock = threading.Lock()
        self._open_alerts: dict[tuple[str, str], Alert] = {}
        self._wheels = {w.name: _WheelStatus() for w in config.wheels}
        self._rates = {w.name: w.sample_rate_hz for w in config.wheels}
        self._worker: threading.Thread | None = None
        self._worker_exc: BaseException | None = None
        self._t_ready: float | None = None
        self._t_start = monotonic()
        self._status_failing = False
        self.stop_duration_s: float | None = None
        self._state = "starting"
        # counters
        self.blocks_dropped = 0
        self.events_dropped = 0
        self.results = 0
        self._rows_waiting = False  # rows submitted since the last writer wake-up (estimation output thread)
        self.alerts_raised = 0
        self.alerts_cleared = 0
        self.stale_aborted: list[int] = []
        self.watchdog_pings = 0
        self.alert_log: list[Alert] = []  # every alert change (bounded), for the demo summary

    # ------------------------------------------------------------------ start
    def start(self) -> LoggerService:
        """Open everything and send ``READY=1`` (see the module docstring); on failure nothing is left
        running and no empty session is left behind."""
        from itire.storage.db import open_database

        self.status_path.parent.mkdir(parents=True, exist_ok=True)
        self.engine = open_database(self.database)
        try:
            self._start()
        except BaseException:
            self._discard_failed_start()
            raise
        self._t_ready = self.monotonic()
        self._state = "running"
        self.notifier.ready(f"logging session {self.session_id} from {self.source}")
        self._write_status_safely()
        log_event(
            logging.INFO,
            "ready",
            session=self.session_id,
            source=self.source,
            database=redact_url(self.database),
            wheels=",".join(w.name for w in self.config.wheels),
            method=self.estimator_settings.method,
            version=__version__,
        )
        return self

    def _start(self) -> None:
        from itire.daq.reader import Reader
        from itire.health import AlertEngine
        from itire.storage.api import start_session
        from itire.storage.writer import StorageWriter

        self.stale_aborted = abort_stale_sessions(self.engine, self.source, self.clock())
        if self.stale_aborted:
            ids = ",".join(map(str, self.stale_aborted))
            log_event(logging.WARNING, "stale_sessions_aborted", sessions=ids)
        self.alerts = AlertEngine(self.alert_config)
        backend = ProcessBackend if self.estimator_settings.workers else InlineBackend
        self.backend = backend(
            self.config, self.estimator_settings, self._handle, self.storage_settings.raw_strain
        )
        wheels = {
            w.name: {"sensor_id": f"node{w.node}", "channels": list(self.backend.channels(w.name))}
            for w in self.config.wheels
        }
        check_name_lengths(self.config, wheels, self.source)
        self.session_id = start_session(
            self.engine,
            source=self.source,
            source_kind="live",
            config=_config_snapshot(self.config),
            tire=self.config.wheels[0].tire,
            wheels=wheels,
            started_s=self.clock(),
        )
        st = self.storage_settings
        self.writer = StorageWriter(
            self.engine,
            self.session_id,
            capacity=st.capacity,
            batch_size=st.batch_size,
            flush_interval_s=st.flush_interval_s,
            on_alert=self._on_storage_alert,
        ).start()
        self.backend.start()
        self._direct = self.options.direct_send and self.backend.process
        self._worker = threading.Thread(target=self._work, name="itire-estimation", daemon=True)
        self._worker.start()
        self.reader = Reader(
            self.bus,
            self.config,
            bus_factory=self.bus_factory,
            on_block=self._on_block,
            on_event=self._on_event,
            recv_timeout=self.options.recv_timeout_s,
            on_batch_end=self._on_batch_end if self._direct else None,
        )
        try:
            self.reader.start()  # opens the bus (through the factory)
        except Exception as exc:
            log_event(
                logging.ERROR, "bus_open_failed", source=self.source, reason=f"{type(exc).__name__}: {exc}"
            )
            self.reader = None
            raise DaqError(f"{self.source}: cannot open the CAN bus: {exc}") from exc

    def _discard_failed_start(self) -> None:
        """Tear down a failed start; its session goes away again if nothing was committed into it."""
        from itire.storage.api import discard_session

        sid = self.session_id
        engine = self.engine
        self.engine = None  # _teardown must not close the session: done here
        try:
            self._teardown(status="aborted", timeout=min(5.0, self.options.stop_timeout_s))
        finally:
            self.engine = engine
        if engine is not None and sid is not None:
            try:
                kept = discard_session(engine, sid)
            except Exception as exc:
                log_event(logging.ERROR, "end_session_failed", reason=_one_line(exc))
            else:
                if kept:
                    log_event(logging.WARNING, "start_failed", session=sid, status="aborted")
                else:
                    log_event(logging.WARNING, "start_failed", session=sid, status="removed (empty)")
        if engine is not None:
            engine.dispose()

    # ------------------------------------------------------------------ producer side (daq worker thread)
    def _put(self, item, wheel: str | None) -> bool:
        try:
            if self._stopping:
                self._queue.put(item, timeout=self.options.stop_timeout_s)
            else:
                self._queue.put_nowait(item)
            return True
        except queue.Full:
            return False

    def _on_block(self, block: SampleBlock) -> None:
        if self._direct:  # sent or queued at the batch's end (_on_batch_end)
            with self._batch_lock:
                self._batch.append(block)
            return
        self._queue_block(block)

    def _queue_block(self, block: SampleBlock) -> bool:
        """Into the queue; full: dropped, counted, and the wheel's next block marked ``gap_before``."""
        if block.wheel in self._gap_pending:
            block = replace(block, gap_before=True)
        if self._put(block, block.wheel):
            self._gap_pending.discard(block.wheel)
            return True
        self.blocks_dropped += 1
        self._gap_pending.add(block.wheel)
        return False

    def _on_event(self, ev: DaqEvent) -> None:
        if ev.kind != "gap":
            log_event(logging.INFO, "daq", kind=ev.kind, wheel=ev.wheel or "-", count=ev.count,
                      detail=ev.detail)  # fmt: skip
        if self._direct:
            with self._batch_lock:
                self._batch.append(ev)
            return
        self._queue_event(ev)

    def _queue_event(self, ev: DaqEvent) -> bool:
        if self._put(ev, ev.wheel):
            return True
        self.events_dropped += 1
        return False

    def _on_batch_end(self) -> None:
        """The DAQ worker after a batch (and the stop, for what a failed one left): the batch's
        blocks and events down the estimator processes' pipes, one message a child, when that
        cannot block (``try_send_many``) and nothing is queued before them (not while stopping:
        the stop's flush goes through the queue); else into the queue, in order, for the
        forwarding thread (a full queue drops and marks the next block ``gap_before``, as ever)."""
        if not self._batch:
            return
        with self._batch_end_lock:
            with self._batch_lock:
                items, self._batch = self._batch, []
                direct = not self._stopping and self._queued == 0
                if not direct:
                    self._queued += len(items)
            if direct:
                gaps, marked = self._gap_pending, items
                if gaps:  # the first block of a wheel after a dropped one
                    marked, seen = [], set()
                    for x in items:
                        if isinstance(x, SampleBlock) and x.wheel in gaps and x.wheel not in seen:
                            seen.add(x.wheel)
                            x = replace(x, gap_before=True)
                        marked.append(x)
                if self.backend.try_send_many(_commands(marked)):
                    if gaps:
                        gaps -= seen
                    return
                with self._batch_lock:
                    self._queued += len(items)
            dropped = 0
            for x in items:
                dropped += not (self._queue_block(x) if isinstance(x, SampleBlock) else self._queue_event(x))
            if dropped:
                with self._batch_lock:
                    self._queued -= dropped

    def _on_storage_alert(self, a: Alert) -> None:
        self._track_alert(a)

    # ------------------------------------------------------------------ estimation worker
    def _work(self) -> None:
        try:
            self._work_loop()
        except BaseException as exc:
            log.exception("event=thread_failed thread=itire-estimation")
            self._worker_exc = exc
            self.failed.set()

    def _work_loop(self) -> None:
        """Forward queued blocks and events, in order, to the estimation backend."""
        crash_at = self.faults.worker_crash_s
        get, get_nowait = self._queue.get, self._queue.get_nowait
        send_many = self.backend.send_many
        direct = self._direct
        stop = False
        while not stop:
            ready = self._t_ready
            if crash_at is not None and ready is not None and self.monotonic() - ready >= crash_at:
                raise RuntimeError("ITIRE_FAULT worker-crash: injected failure of the estimation worker")
            try:
                items = [get(timeout=0.1)]
            except queue.Empty:
                continue
            # what else is queued (the other wheels' blocks of the same DAQ batch) goes in one message
            while len(items) < 64:
                try:
                    items.append(get_nowait())
                except queue.Empty:
                    break
            for k, item in enumerate(items):
                if item is _STOP:
                    stop = True
                    del items[k:]
                    break
            cmds = _commands(items)
            if cmds:
                send_many(cmds)
            if direct and items:  # sent: a batch may go direct again once nothing is queued
                with self._batch_lock:
                    self._queued -= len(items)
        send_many([("flush", None)])  # estimate what is complete; the backend answers "done" last

    def _handle(self, kind: str, obj) -> None:
        """One output of the estimation backend (one thread: the worker, or the process reader)."""
        if kind == "result":  # a wheel revolution: its sensors', fused and smoothed rows
            self._publish(obj)
            self._rows_waiting = True
        elif kind == "batch_end":  # the outputs of one command are in: commit their rows now (together)
            if self._rows_waiting:
                self._rows_waiting = False
                self.writer.wake()  # not after the writer's flush interval
        elif kind == "event":
            self.writer.submit(obj)
            for a in self.alerts.process_event(obj):
                self._alert(a)
        elif kind == "done":
            for a in self.alerts.open_alerts():  # final counts of what is still open
                self.writer.submit(a)

    def _publish(self, res: RevolutionResult) -> None:
        from itire.storage.writer import RawStrainItem

        # the revolution's rows in one transaction: the sensors with fusion's verdict in their flags
        self.writer.submit_many(res.rows())
        if self.storage_settings.raw_strain:
            rate = self._rates[res.wheel]
            self.writer.submit_many(
                RawStrainItem(r.wheel, r.channel, r.index, r.t_start_s, rate, r.strain_ue)
                for r in res.revolutions
            )
        for a in self.alerts.process_revolution(res.alert_group()):
            self._alert(a)
        if self.publisher is not None:  # the dash logger's frame
            sent = (res.smoothed if self.publish_settings.use == "smoothed" else None) or res.fused
            if sent is not None:
                self.publisher.publish(sent)
        self.results += 1
        best = res.smoothed or res.fused
        with self._lock:
            ws = self._wheels[res.wheel]
            ws.revolutions += 1
            if res.fused is not None:
                ws.last = {
                    "revolution": res.revolution,
                    "t": res.fused.t_end_s,
                    "fz_n": res.fused.fz_n,
                    "fx_n": res.fused.fx_n,
                    "speed_mps": res.fused.speed_mps,
                    "fz_smooth_n": best.fz_n,
                    "fx_smooth_n": best.fx_n,
                    "residual_ue": res.fused.residual_ue,
                }

    def _alert(self, a: Alert) -> None:
        self.writer.submit(a)
        self._track_alert(a)

    def _track_alert(self, a: Alert) -> None:
        key = (a.wheel, a.rule)
        with self._lock:
            was_open = key in self._open_alerts
            if a.state == "open":
                self._open_alerts[key] = a
            else:
                self._open_alerts.pop(key, None)
            if len(self.alert_log) < 10_000:
                self.alert_log.append(a)
        if a.state == "open" and not was_open:
            self.alerts_raised += 1
            log_event(logging.WARNING, "alert_raised", rule=a.rule, wheel=a.wheel, severity=a.severity,
                      value=a.value, message=a.message)  # fmt: skip
        elif a.state == "cleared" and was_open:
            self.alerts_cleared += 1
            log_event(logging.INFO, "alert_cleared", rule=a.rule, wheel=a.wheel, message=a.message)

    # ------------------------------------------------------------------ main loop
    def check_threads(self) -> str | None:
        """A one-line description of the first dead thread, or None when all are alive."""
        if self._worker_exc is not None:
            return f"estimation worker failed: {self._worker_exc!r}"
        if self._worker is not None and not self._worker.is_alive() and not self._stopping:
            return "estimation worker exited"
        if self.backend is not None and self.backend.process:
            if self.backend.exception is not None:
                return f"estimation output failed: {self.backend.exception!r}"
            if not self.backend.alive() and not self._stopping:
                return f"estimator process exited ({self.backend.proc.exitcode})"
        if self.reader is not None:
            if self.reader.exception is not None:
                return f"acquisition failed: {self.reader.exception!r}"
            if not self.reader.running and not self._stopping:
                return "acquisition threads exited"
        if self.writer is not None:
            try:
                self.writer.check()
            except Exception as exc:
                return str(exc)
            if not self.writer.status().alive and not self._stopping:
                return "storage writer exited"
        return None

    def run(self, stop: threading.Event | None = None, until: Callable[[], bool] | None = None) -> int:
        """The main loop; returns the exit code (0 after a graceful stop, 1 when a thread died).

        Ends when ``stop`` (default :attr:`stop_event`) is set or ``until()`` returns True, then
        calls :meth:`stop`. An exception in the loop itself is a failure (exit 1), not an escape.
        """
        try:
            return self._run(stop or self.stop_event, until)
        except Exception as exc:
            log.exception("event=thread_failed thread=main")
            return self._fail(f"main loop failed: {_one_line(exc)}")

    def _run(self, stop: threading.Event, until: Callable[[], bool] | None) -> int:
        opts = self.options
        wd = watchdog_interval()
        hang_at = self.faults.hang_s
        step = self.faults.clock_step
        next_ping = self.monotonic()
        next_status = self.monotonic() + opts.status_interval_s
        if wd is not None:
            log_event(logging.INFO, "watchdog", interval_s=wd)
        while not stop.is_set() and not self._signalled():
            now = self.monotonic()
            if hang_at is not None and self._t_ready is not None and now - self._t_ready >= hang_at:
                log_event(logging.WARNING, "fault_injected", fault="hang", note="no more watchdog pings")
                while not stop.wait(0.5) and not self._signalled():
                    pass
                break
            if step is not None and self._t_ready is not None and now - self._t_ready >= step[0]:
                step_wall_clock(step[1])
                if self.clock is REAL_TIME:
                    self.clock = time.time
                log_event(logging.WARNING, "fault_injected", fault="clock-step", offset_s=step[1])
                step = None
            failure = self.check_threads()
            if failure is not None:
                return self._fail(failure)
            if wd is not None and now >= next_ping:
                if self.notifier.watchdog():
                    self.watchdog_pings += 1
                next_ping = now + wd
            if now >= next_status:
                self._write_status_safely()
                next_status = now + opts.status_interval_s
            if until is not None and until():
                break
            stop.wait(min(opts.tick_s, wd) if wd is not None else opts.tick_s)
        return self.stop()

    def _fail(self, failure: str) -> int:
        if self.exit_code is not None:
            return self.exit_code
        self.failure = failure
        self._state = "failed"
        log_event(logging.ERROR, "failed", reason=failure, note="watchdog pings stopped")
        self.notifier.status(f"failed: {failure}")
        self._teardown(status="aborted", timeout=min(10.0, self.options.stop_timeout_s))
        self.exit_code = 1
        return 1

    def stop(self) -> int:
        """Graceful stop (see the module docstring); returns 0, or 1 if something failed on the way."""
        if self.exit_code is not None:
            return self.exit_code
        self._state = "stopping"
        self.notifier.stopping(f"stopping session {self.session_id}")
        log_event(logging.INFO, "stopping", session=self.session_id)
        t0 = time.monotonic()
        ok = self._teardown(status="closed", timeout=self.options.stop_timeout_s)
        self.stop_duration_s = time.monotonic() - t0
        self.exit_code = 0 if ok else 1
        return self.exit_code

    def _teardown(self, status: str, timeout: float) -> bool:
        """Stop every part within ``timeout`` seconds in all (one deadline shared by the steps)."""
        from itire.storage.api import end_session

        deadline = time.monotonic() + timeout

        def left(floor: float = 0.1) -> float:
            return max(floor, deadline - time.monotonic())

        ok = True
        self._stopping = True
        if self.reader is not None:
            # flushes pending samples into the queue; a publishing logger keeps the bus for the last frames
            try:
                self.reader.stop(left() / 4, close_bus=self.publisher is None)
            except Exception as exc:
                log_event(logging.ERROR, "reader_stop_failed", reason=_one_line(exc))
                ok = False
            if self.reader.exception is not None:
                ok = False
            self._on_batch_end()  # what a failed DAQ worker collected: into the queue (stopping)
        if self._worker is not None and self._worker.is_alive():
            try:
                self._queue.put(_STOP, timeout=left() / 3)
            except queue.Full:
                ok = False
            self._worker.join(left() / 3)
            if self._worker.is_alive() or self._worker_exc is not None:
                ok = False
        if self.backend is not None:
            try:
                if self._worker_exc is not None and not self._flush_after_crash(left() / 2):
                    ok = False
                if self._worker_exc is None and not self.backend.join(left() / 2):
                    ok = False
                if getattr(self.backend, "exception", None) is not None:
                    ok = False
            finally:
                self.backend.close()  # the child terminated, then killed (bounded)
        if self.reader is not None:
            self.reader.close_bus()
        if self.writer is not None:
            try:
                ok = self.writer.stop(left() * 0.8) and ok
            except Exception as exc:
                log_event(logging.ERROR, "writer_failed", reason=_one_line(exc))
                ok = False
        if self.engine is not None and self.session_id is not None:
            final = status if ok or status == "aborted" else "aborted"
            delay = 0.05
            while True:  # the session must not stay "open": retry until the deadline
                try:
                    end_session(self.engine, self.session_id, status=final, ended_s=self.clock())
                    break
                except Exception as exc:
                    if time.monotonic() + delay >= deadline:
                        log_event(logging.ERROR, "end_session_failed", reason=_one_line(exc),
                                  note="the next start marks the session aborted")  # fmt: skip
                        ok = False
                        break
                    time.sleep(delay)  # backoff between attempts against a failing database
                    delay = min(delay * 2, 1.0)
        self._state = "stopped" if status == "closed" and ok else "failed"
        self._write_status_safely()
        ws = self.writer.status() if self.writer is not None else None
        log_event(
            logging.INFO if ok else logging.ERROR,
            "stopped",
            session=self.session_id,
            status=status if ok else "aborted",
            revolutions=self.results,
            committed_rows=ws.committed_revolutions if ws else 0,
            dropped=(ws.dropped if ws else 0) + self.blocks_dropped,
            alerts_raised=self.alerts_raised,
            stop_s=timeout - (deadline - time.monotonic()),
        )
        if self.engine is not None:
            self.engine.dispose()
        return ok

    def _flush_after_crash(self, timeout: float) -> bool:
        """The forwarding thread died: the stage still holds the groups pending (r3's rows wait a
        third of a turn for theirs), so ask it for a final flush; True when it answered in time."""
        if self._worker is not None and self._worker.is_alive():
            return False  # hung, not dead: it may still be inside the stage
        if self.backend.process and not self.backend.alive():
            return False
        try:
            if not self.backend.try_flush(timeout / 2):
                return False
            return self.backend.join(timeout / 2) if self.backend.process else True
        except Exception as exc:
            log_event(logging.ERROR, "flush_failed", reason=_one_line(exc))
            return False

    def install_signal_handlers(self) -> None:
        """SIGTERM and SIGINT stop the service (call from the main thread).

        The handler only appends the signal number to :attr:`signals` (``list.append`` takes no
        lock); the main loop, which never waits longer than ``tick_s``, logs it and sets the stop
        event. A Python signal handler runs in the main thread between two bytecodes, which may be
        inside ``Event.wait`` while that thread holds the event's internal (non-reentrant) lock:
        ``Event.set`` or logging from the handler then deadlocks the main loop for good. That
        happened once in the UML chain check (SIGTERM from ``BindsTo=`` while the threads were busy
        with the vanished bus): the unit sat in ``stop-sigterm`` until systemd killed it and the
        session stayed open.
        """

        def handler(signum, _frame) -> None:
            self.signals.append(signum)

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)

    def _signalled(self) -> bool:
        """True once a signal was recorded by the handler (logged here, outside the handler)."""
        while self._signals_seen < len(self.signals):
            signum = self.signals[self._signals_seen]
            self._signals_seen += 1
            log_event(logging.INFO, "signal", signal=signal.Signals(signum).name)
            self.stop_event.set()
        return self._signals_seen > 0

    # ------------------------------------------------------------------ status
    def status(self) -> dict[str, Any]:
        """The status document (see :mod:`itire.service.status`)."""
        now_m = self.monotonic()
        counters: dict[str, Any] = {}
        if self.reader is not None:
            counters.update(self.reader.counters())
        counters.update(
            estimation_queue=self._queue.qsize(),
            blocks_dropped=self.blocks_dropped,
            events_dropped=self.events_dropped,
            estimate_errors=self.backend.estimate_errors if self.backend else 0,
            revolutions=self.results,
            alerts_raised=self.alerts_raised,
            alerts_cleared=self.alerts_cleared,
            watchdog_pings=self.watchdog_pings,
        )
        if self.publisher is not None:
            pc = self.publisher.counters()
            counters.update(published=pc["sent"], publish_dropped=pc["dropped"])
            counters.update(
                published_lateral=pc["lateral_sent"], publish_lateral_dropped=pc["lateral_dropped"]
            )
        ws = self.writer.status() if self.writer is not None else None
        writer = {} if ws is None else {
            "buffered": ws.buffered, "pending": ws.pending, "committed_batches": ws.committed_batches,
            "committed_revolutions": ws.committed_revolutions, "committed_events": ws.committed_events,
            "dropped": ws.dropped, "retries": ws.retries, "failing": ws.failing, "last_error": ws.last_error,
        }  # fmt: skip
        with self._lock:
            open_alerts = list(self._open_alerts.values())
            wheels = {}
            for name, w in self._wheels.items():
                frames = int(counters.get(f"{name}.frames", 0))
                dt = max(now_m - getattr(self, "_status_t", self._t_start), 1e-9)
                if getattr(self, "_status_t", None) is not None:
                    w.fps = (frames - w.frames_prev) / dt
                    w.rps = (w.revolutions - w.revs_prev) / dt
                w.frames_prev, w.revs_prev = frames, w.revolutions
                wheels[name] = {
                    "frames": frames,
                    "frames_per_s": w.fps,
                    "gaps": int(counters.get(f"{name}.gaps", 0)),
                    "missing_samples": int(counters.get(f"{name}.missing_samples", 0)),
                    "revolutions": w.revolutions,
                    "revolutions_per_s": w.rps,
                    "last": dict(w.last) if w.last else None,
                    "alerts": [_alert_doc(a) for a in open_alerts if a.wheel == name],
                }
        self._status_t = now_m
        return redact_mapping(
            {
                "version": STATUS_VERSION,
                "time": self.clock(),
                "pid": os.getpid(),
                "state": self._state,
                "session": self.session_id,
                "uptime_s": now_m - self._t_start,
                "source": self.source,
                "database": redact_url(self.database),
                "counters": counters,
                "writer": writer,
                "wheels": wheels,
                "alerts": [_alert_doc(a) for a in open_alerts],
                "message": self.failure or "",
            }
        )

    def _write_status_safely(self) -> None:
        """Write the status file; a failure (disk full, read-only) is logged once per episode, not fatal."""
        try:
            self._write_status()
        except OSError as exc:
            if not self._status_failing:
                self._status_failing = True
                log_event(logging.WARNING, "status_write_failed", path=str(self.status_path),
                          reason=_one_line(exc), note="retried every interval")  # fmt: skip
            return
        if self._status_failing:
            self._status_failing = False
            log_event(logging.INFO, "status_write_recovered", path=str(self.status_path))

    def _write_status(self) -> None:
        doc = self.status()
        write_status(self.status_path, doc)
        parts = [f"session {self.session_id}"]
        for name, w in doc["wheels"].items():
            last = w["last"]
            fz = f"{last['fz_smooth_n']:.0f} N" if last and last.get("fz_smooth_n") is not None else "-"
            parts.append(f"{name} {w['frames_per_s']:.0f} fr/s Fz {fz}")
        if doc["alerts"]:
            parts.append(f"{len(doc['alerts'])} alert(s)")
        if self._state == "running":
            self.notifier.status(", ".join(parts))


def _alert_doc(a: Alert) -> dict[str, Any]:
    return {
        "rule": a.rule,
        "wheel": a.wheel,
        "severity": a.severity,
        "value": a.value,
        "count": a.count,
        "first_seen_s": a.first_seen_s,
        "last_seen_s": a.last_seen_s,
        "message": a.message,
    }


def _config_snapshot(config) -> dict[str, Any]:
    """A JSON-able snapshot of the configuration for the session row (secrets masked)."""
    return redact_mapping(
        {
            "source": config.source,
            "bus": dict(config.bus.kwargs),
            "wheels": [
                {
                    "name": w.name,
                    "node": w.node,
                    "sample_rate_hz": w.sample_rate_hz,
                    "channels": list(w.channels),
                    "signals": list(w.signals),
                    "tire": None if w.tire_path is None else str(w.tire_path),
                    "rosettes": [
                        {"name": r.name, "mount_angle_rad": r.mount_angle_rad} for r in w.layout.rosettes
                    ],
                }
                for w in config.wheels
            ],
            "storage": dict(config.storage),
            "alerts": _plain(config.alerts),
            "estimator": _plain(config.estimator),
            "publish": _plain(config.publish),
        }
    )


def _plain(obj: Any) -> Any:
    if hasattr(obj, "items"):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
