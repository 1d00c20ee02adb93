"""Live acquisition over an injected python-can bus: a thin receive thread and a batching worker.

Threads
    *receive* (``itire-daq-rx``): receives in chunks and only enqueues them. On python-can's
    SocketCAN bus (``daq.bulk_receive``, the default) a chunk is one ``recvmmsg`` call on the
    bus's raw socket (:mod:`itire.daq.bulk`: up to :attr:`Reader.chunk_frames` frames with their
    kernel timestamps, as numpy columns, no Python per frame); on every other bus it is a
    blocking ``bus.recv(timeout)`` for the first frame and ``bus.recv(0)`` for what the bus
    already holds, the python-can Messages kept as they are (no per-frame tuple or copy). Once the
    bus is drained the thread sleeps until its next turn is due, :attr:`Reader.pace_s` after the
    last (:func:`receive_pace`: ``batch_interval_s`` where the bus can hold a batch's frames, else
    5 ms, at most a quarter of it), so that frames gather in the bus's queue or socket buffer: one
    wake-up per turn instead of one per frame. When ``queue_size`` frames are already waiting a chunk
    is dropped and its frames counted as ``queue_dropped``. A ``CanError`` or
    ``OSError`` from ``recv`` (bus error, bus-off, a vanished interface) is recorded as a
    ``bus_error`` event and the thread reconnects with exponential backoff
    (``reconnect_initial_s`` doubling to ``reconnect_max_s``): through the ``bus_factory``
    when one is given (the old bus is shut down, the new one gets the same filters; a
    ``reconnect`` event when it works), otherwise by retrying ``recv`` on the same bus.
    *worker* (``itire-daq-worker``): drains the queue in batches of about ``batch_size`` frames
    (whole chunks): woken by the receive thread's chunk when that thread paces the batches, else
    every ``batch_interval_s``; turns them into columns (:func:`chunk_columns`: one C-level pass per field
    of the Messages), writes them to the raw recording when configured, and runs the shared decode path
    (:class:`itire.daq.assembler.FrameProcessor`: decode, gaps/duplicates/order, conversion,
    timing). SampleBlocks go to ``on_block`` (a callable) or, by default, a bounded queue
    (:attr:`Reader.blocks`; when full the block is dropped and counted as ``blocks_dropped``).

Filters
    Each configured node's ID block is set as a kernel/hardware filter on buses that filter
    there (:func:`filters_in_hardware`: socketcan); software-filtering buses get none, so their
    error frames are counted (python-can's software filter would drop them).

Failures
    Nothing a frame contains can raise in the worker (the codec only flags). Any other
    exception in either thread is kept; :meth:`Reader.check` re-raises it (as
    :class:`~itire.errors.DaqError` from the original) so the owner can stop and exit non-zero
    (cf. canopen ``Network.check()``); :attr:`Reader.failed` is an Event set at that moment.

Only the CLI/service turns configuration into ``can.Bus(**config.bus.bus_kwargs())``; this
module never builds a bus itself unless handed a factory.
"""

from __future__ import annotations

import functools
import itertools
import logging
import math
import operator
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import can
import numpy as np

from itire.daq.assembler import FrameProcessor
from itire.daq.codec import pack_payloads
from itire.errors import DaqError
from itire.records import DaqEvent, SampleBlock

log = logging.getLogger(__name__)

_TS = operator.attrgetter("timestamp")
_ID = operator.attrgetter("arbitration_id")
_DATA = operator.attrgetter("data")
_ERR = operator.attrgetter("is_error_frame")


def message_columns(msgs: list) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """python-can Messages -> ``(ts, ids, data (M, 8|64) uint8, lengths, err)``: one C-level pass
    per field (``map`` of an ``attrgetter``), no Python code per frame; ``err`` None when no
    Message is an error frame (the decode then skips its test)."""
    n = len(msgs)
    ts = np.fromiter(map(_TS, msgs), np.float64, n)
    ids = np.fromiter(map(_ID, msgs), np.int64, n)
    # error frames are rare: a C-level any() first, the column only when there is one
    err = np.fromiter(map(_ERR, msgs), np.bool_, n) if any(map(_ERR, msgs)) else None
    data, lengths = pack_payloads(list(map(_DATA, msgs)), None)
    return ts, ids, data, lengths, err


def chunk_columns(chunks: list) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """The receive thread's chunks (lists of Messages, or :class:`itire.daq.bulk.RawChunk`) in
    arrival order -> one batch of columns (see :meth:`FrameProcessor.process_columns`)."""
    if len(chunks) == 1 and type(chunks[0]) is list:  # the common case: one chunk per batch
        return message_columns(chunks[0])
    if all(isinstance(c, list) for c in chunks):
        return message_columns(chunks[0] if len(chunks) == 1 else list(itertools.chain.from_iterable(chunks)))
    parts = [message_columns(c) if isinstance(c, list) else c.columns() for c in chunks]
    if len(parts) == 1:
        return parts[0]
    width = max(p[2].shape[1] for p in parts)
    data = [
        p[2] if p[2].shape[1] == width else np.pad(p[2], ((0, 0), (0, width - p[2].shape[1]))) for p in parts
    ]
    ts, ids, lengths = (np.concatenate([p[j] for p in parts]) for j in (0, 1, 3))
    err = None
    if any(p[4] is not None for p in parts):
        err = np.concatenate([np.zeros(p[0].shape[0], np.bool_) if p[4] is None else p[4] for p in parts])
    return ts, ids, np.concatenate(data), lengths, err


#: python-can writer class per recording format
WRITER_SUFFIX = {"blf": ".blf", "asc": ".asc", "log": ".log", "mf4": ".mf4"}


def open_recording(path, fmt: str, max_bytes: int = 0):
    """A python-can writer for raw frames: ``can.Logger`` or ``can.SizedRotatingLogger``."""
    path = str(path)
    suffix = WRITER_SUFFIX[fmt]
    if not path.lower().endswith(suffix):
        path += suffix
    if max_bytes:
        return can.SizedRotatingLogger(base_filename=path, max_bytes=max_bytes)
    return can.Logger(path)


def bus_socket(bus):
    """The kernel socket under a python-can bus, or None: ``bus.socket`` (socketcan), else the
    ``udp_multicast`` bus's, one level down (python-can 4.6 names it ``_multicast._socket``)."""
    import socket

    for holder, name in ((bus, "socket"), (getattr(bus, "_multicast", None), "socket"),
                         (getattr(bus, "_multicast", None), "_socket")):  # fmt: skip
        sock = getattr(holder, name, None)
        if isinstance(sock, socket.socket):
            return sock
    return None


def enlarge_receive_buffer(bus, size: int) -> int | None:
    """Ask for a ``size``-byte kernel receive buffer on a socket-based bus (socketcan, udp_multicast).

    A reader starved of CPU for a moment (one slow core) otherwise loses frames in the kernel:
    the default buffer holds only a few hundred CAN frames. Tries ``SO_RCVBUFFORCE`` (root),
    then ``SO_RCVBUF`` (capped by ``net.core.rmem_max``). Returns the size granted, None when the
    bus has no socket.
    """
    import socket

    sock = bus_socket(bus)
    if size <= 0 or sock is None:
        return None
    for opt in (getattr(socket, "SO_RCVBUFFORCE", 33), socket.SO_RCVBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, size)
            break
        except OSError:
            continue
    try:
        return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
    except OSError:
        return None


#: frames/s a bus may carry at most, for :func:`receive_pace` (a 1 Mbit/s classical CAN bus carries
#: ~8,900; margin for a faster one)
PACE_MAX_FRAMES_PER_S = 20_000
#: kernel receive-buffer bytes one frame may take (an skb's truesize: ~0.7-1 KB for a CAN frame)
PACE_BYTES_PER_FRAME = 2048


#: how far behind the clock the silence check may judge (x ``daq.silence_timeout_s``) while the
#: receive thread still takes its turns: a process starved of CPU for seconds (user-mode Linux's
#: one CPU under load: the frames waited 2-10 s in the socket) does not make its nodes look silent
SILENCE_BEHIND_MAX = 10.0


def receive_pace(batch_interval_s: float, rcvbuf_bytes: int | None, has_socket: bool) -> float:
    """The receive thread's turn, s: ``batch_interval_s`` (one wake-up per batch; the worker then
    wakes on the chunk: two wake-ups per batch instead of six) where the bus can hold a whole
    batch interval of frames meanwhile (a bus without a kernel socket: its own queue; a socket
    whose granted buffer holds ``batch_interval_s * PACE_MAX_FRAMES_PER_S`` frames of
    ``PACE_BYTES_PER_FRAME``), else 5 ms (at most a quarter of ``batch_interval_s``): a kernel
    buffer left at its default (~208 KB without ``net.core.rmem_max`` raised) holds ~250 frames,
    fewer than 25 ms of four wheels."""
    if batch_interval_s <= 0:
        return 0.0
    need = batch_interval_s * PACE_MAX_FRAMES_PER_S * PACE_BYTES_PER_FRAME
    if not has_socket or (rcvbuf_bytes is not None and rcvbuf_bytes >= need):
        return batch_interval_s
    return min(0.005, batch_interval_s / 4)


def filters_in_hardware(bus: can.BusABC) -> bool:
    """Whether ``bus`` filters IDs in the kernel or the hardware (its interface implements
    ``BusABC._apply_filters``, e.g. socketcan, which passes error frames through
    ``CAN_RAW_ERR_FILTER`` whatever the ID filters).

    Other buses (``virtual``, ``udp_multicast``, ...) filter in ``recv`` in Python, where a
    filter drops error frames (their IDs are error classes) before anyone counts them; the
    reader gives those no filter: the decode path counts other nodes' and unknown frames itself,
    vectorised, faster than python-can's per-frame check.
    """
    return type(bus)._apply_filters is not can.BusABC._apply_filters


class Reader:
    """Acquire SampleBlocks from a python-can bus.

    Parameters
    ----------
    bus : a ``can.BusABC`` (injected; the caller owns it and shuts it down), or ``None`` when
        ``bus_factory`` is given.
    config : :class:`itire.config.Config` (wheels, ``daq`` settings).
    bus_factory : callable returning a new bus; used for the first bus when ``bus`` is None and
        for reconnecting (the reader then owns and shuts down the buses it made).
    on_block : callable receiving each SampleBlock on the worker thread (instead of the queue).
    on_event : callable receiving each DaqEvent (worker thread).
    on_batch_end : callable (no arguments) called on the worker thread after each wake-up's
        blocks and events have been handed on (and once after the final flush): where a caller
        that collects them sends a batch on at once.
    recv_timeout : seconds of ``bus.recv`` per loop (how fast ``stop`` is noticed); tests shrink it.
    """

    def __init__(
        self,
        bus: can.BusABC | None,
        config,
        bus_factory: Callable[[], can.BusABC] | None = None,
        on_block: Callable[[SampleBlock], Any] | None = None,
        on_event: Callable[[DaqEvent], Any] | None = None,
        recv_timeout: float = 0.05,
        record: bool = True,
        on_batch_end: Callable[[], Any] | None = None,
    ) -> None:
        if bus is None and bus_factory is None:
            raise ValueError("Reader needs a bus or a bus_factory")
        self.config = config
        self.settings = config.daq
        self.contract = config.contract()
        self.processor = FrameProcessor(config.wheels, self.contract, self.settings.reorder_window)
        self.processor.events.listener = on_event
        self._bus = bus
        self._owns_bus = bus is None
        self._factory = bus_factory
        self.on_block = on_block
        self.on_event = on_event
        self.on_batch_end = on_batch_end
        self.recv_timeout = recv_timeout
        self.drain_s = 0.5  # longest drain of the bus on stop (svc: a live node keeps sending)
        self.frames: queue.SimpleQueue = queue.SimpleQueue()  # chunks: lists of Messages / RawChunks
        #: frames per receive chunk (one queue entry)
        self.chunk_frames = 512
        #: the receive thread's turn, s (frames gather meanwhile); None: :func:`receive_pace` for each
        #: bus (at start and after a reconnect)
        self.pace_s: float | None = None
        self._pace = min(0.005, self.settings.batch_interval_s / 4)  # in use (set with the bus)
        #: the receive thread's :class:`itire.daq.bulk.BulkReceiver` (None: python-can's ``recv``)
        self.bulk_receiver = None
        self._put_frames = 0  # frames enqueued (written by the receive thread only)
        self._got_frames = 0  # frames dequeued (written by the worker only)
        # monotonic time up to which the receive thread has handed over all the bus held (it
        # found the bus empty after it): the worker judges silence on what it has seen, so a
        # starved receive thread does not make a node look silent (written by the receive thread)
        self._rx_drained = time.monotonic()
        self._rx_turn = self._rx_drained  # monotonic start of the receive thread's latest turn
        self.blocks: queue.Queue = queue.Queue(maxsize=self.settings.output_queue_size)
        self._rx_events: queue.SimpleQueue = queue.SimpleQueue()
        self.queue_dropped = 0
        self.frames_received = 0
        self.blocks_dropped = 0
        self.reconnects = 0
        self.bus_errors = 0
        self._stop = threading.Event()
        self.failed = threading.Event()
        self.exception: BaseException | None = None
        self._recording = None
        self._record_cfg = self.settings.recording if record else None
        self._rx = threading.Thread(
            target=self._guard, args=(self._rx_loop,), name="itire-daq-rx", daemon=True
        )
        self._worker = threading.Thread(
            target=self._guard, args=(self._work_loop,), name="itire-daq-worker", daemon=True
        )
        # host clock of the silence check: the wall clock of the frames' timestamps, looked up at
        # each call (a process-wide change of time.time, such as a test's clock step, is seen)
        self.clock: Callable[[], float] = lambda: time.time()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Reader:
        if self._bus is None:
            self._bus = self._factory()
        self._apply_filters(self._bus)
        if self._record_cfg is not None:
            r = self._record_cfg
            self._recording = open_recording(r.path, r.format, r.max_bytes)
        self._worker.start()
        self._rx.start()
        return self

    def stop(self, timeout: float = 5.0, close_bus: bool = True) -> None:
        """Stop both threads, flush the pending samples and the recording; then shut down a bus the
        reader made (``close_bus=False``: later, by :meth:`close_bus`, e.g. after the last frames
        the logger sends)."""
        self._stop.set()
        for t in (self._rx, self._worker):
            if t.is_alive():
                t.join(timeout)
        if close_bus:
            self.close_bus()

    def close_bus(self) -> None:
        """Shut down the bus if the reader made it (idempotent)."""
        if self._owns_bus and self._bus is not None:
            try:
                self._bus.shutdown()
            except Exception as exc:  # shutting down a broken bus must not hide the real error
                log.warning("bus shutdown failed: %s", exc)
            self._owns_bus = False

    def __enter__(self) -> Reader:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def bus(self) -> can.BusABC | None:
        """The bus in use now (a reconnect replaces it)."""
        return self._bus

    def check(self) -> None:
        """Re-raise a failure of the receive or worker thread (as DaqError)."""
        if self.exception is not None:
            raise DaqError(f"acquisition thread failed: {self.exception!r}") from self.exception

    @property
    def running(self) -> bool:
        return self._rx.is_alive() and self._worker.is_alive()

    def counters(self) -> dict[str, int]:
        """Everything counted: decode path counters plus queue/bus counters."""
        c = self.processor.counters()
        c.update(
            frames_received=self.frames_received,
            queue_dropped=self.queue_dropped,
            blocks_dropped=self.blocks_dropped,
            reconnects=self.reconnects,
            bus_errors=self.bus_errors,
        )
        return c

    @property
    def events(self) -> list[DaqEvent]:
        return list(self.processor.events)

    # ------------------------------------------------------------------ threads
    def _guard(self, loop: Callable[[], None]) -> None:
        try:
            loop()
        except BaseException as exc:
            log.exception("%s failed", threading.current_thread().name)
            if self.exception is None:
                self.exception = exc
            self.failed.set()
            self._stop.set()

    def _apply_filters(self, bus: can.BusABC) -> None:
        if filters_in_hardware(bus):
            bus.set_filters(self.processor.filters())
        granted = enlarge_receive_buffer(bus, self.settings.socket_rcvbuf_bytes)
        if self.pace_s is not None:
            self._pace = self.pace_s
        else:  # a turn well inside the silence timeout (frames waiting in the bus are not seen)
            pace = receive_pace(self.settings.batch_interval_s, granted, bus_socket(bus) is not None)
            self._pace = min(pace, self.settings.silence_timeout_s / 4)

    def _rx_loop(self) -> None:
        """Receive in chunks: a blocking ``recv`` for the first frame, then what the bus already
        holds without blocking (``recv(0)``), one queue entry per chunk; when the bus is drained the
        thread sleeps until its next turn (``pace_s`` after the last) so frames gather (one wake-up
        per turn, not one per frame)."""
        put = self.frames.put
        limit = self.settings.queue_size
        delay = self.settings.reconnect_initial_s
        stop = self._stop
        sleep = time.sleep  # the pause: cheaper than stop.wait (no Condition per pause), <= 5 ms
        timeout = self.recv_timeout
        chunk_max = self.chunk_frames
        drained = 0
        drain_until = None
        bulk = bulk_bus = None
        monotonic = time.monotonic
        due = monotonic()  # the next turn
        batch_size = self.settings.batch_size
        turn: list = []  # this turn's chunks, not yet handed over
        turn_frames = 0

        def hand_over() -> None:
            nonlocal turn_frames
            for c in turn:
                put(c)
            turn.clear()
            turn_frames = 0

        while True:
            t_turn = monotonic()  # what the bus held at this instant is all handed over once drained
            self._rx_turn = t_turn
            draining = stop.is_set()  # stop: take what the bus already holds, then end
            if draining and drain_until is None:
                drain_until = time.monotonic() + self.drain_s  # a node that never pauses: bounded
            if draining and (drained >= limit or time.monotonic() >= drain_until):
                hand_over()
                break
            bus = self._bus
            if bus is not bulk_bus:  # the first bus, or a new one after a reconnect
                bulk_bus, bulk = bus, self._bulk_for(bus)
                self.bulk_receiver = bulk
            full = False
            try:
                if bulk is not None:
                    chunk = bulk.recv(min(timeout, 0.01) if draining else timeout)
                    n = 0 if chunk is None else len(chunk)
                    full = n >= bulk.max_frames
                else:
                    recv = bus.recv
                    msg = recv(min(timeout, 0.01) if draining else timeout)
                    if msg is None:
                        chunk, n = None, 0
                    else:  # then what the bus already holds, without blocking: no Python per frame here
                        chunk = [msg]
                        more = iter(functools.partial(recv, 0.0), None)  # recv(0) until it gives None
                        chunk.extend(itertools.islice(more, chunk_max - 1))
                        n = len(chunk)
                        full = n >= chunk_max
            except (can.CanError, OSError, ValueError) as exc:  # ValueError: recv on a closed socket
                hand_over()
                self._rx_drained = math.inf  # no bus to wait for: silence is judged by the clock
                if draining:
                    break
                self.bus_errors += 1
                self._rx_events.put(
                    DaqEvent(time.time(), "bus_error", None, 1, f"{type(exc).__name__}: {exc}")
                )
                delay = self._recover(delay)
                continue
            if not n:
                hand_over()
                self._rx_drained = monotonic()  # the bus was empty when recv gave up
                if draining:
                    break
                continue
            delay = self.settings.reconnect_initial_s
            # the thin listener: enqueue the chunk, nothing else; the chunks of one turn are handed
            # over together when the bus is drained (one batch for the worker), or once they hold
            # batch_size frames (a bus that is never drained)
            if self._put_frames - self._got_frames + n <= limit:
                self._put_frames += n
                turn.append(chunk)
                turn_frames += n
            else:
                self.queue_dropped += n
            self.frames_received += n
            drained += n if draining else 0
            if not full or draining or turn_frames >= batch_size:
                hand_over()
                if not full:  # drained: everything the bus held at t_turn is in the queue
                    self._rx_drained = t_turn
            pace = self._pace
            if not full and not draining and pace > 0:
                # let frames gather in the bus (its queue / socket buffer) until the next turn is due
                due += pace
                wait = due - monotonic()
                if wait <= 0:  # late (a long drain, a starved thread): the next turn a pace from now
                    wait = pace
                    due = monotonic() + pace
                if wait <= 0.1:
                    sleep(wait)
                else:  # a long interval: stop is noticed meanwhile
                    stop.wait(wait)

    def _bulk_for(self, bus):
        """The bulk receiver of ``bus`` (SocketCAN: ``recvmmsg`` on its raw socket), or None."""
        if not self.settings.bulk_receive:
            return None
        from itire.daq.bulk import bulk_receiver

        return bulk_receiver(bus, self.chunk_frames)

    def _recover(self, delay: float) -> float:
        """Wait ``delay`` (or until stopped), rebuild the bus if we can; returns the next delay."""
        while not self._stop.wait(delay):
            if self._factory is None:
                return min(2 * delay, self.settings.reconnect_max_s)
            old = self._bus
            try:
                if old is not None:
                    old.shutdown()
            except Exception as exc:
                log.debug("shutdown of the failed bus: %s", exc)
            try:
                bus = self._factory()
                self._apply_filters(bus)
            except (can.CanError, OSError, ValueError) as exc:
                self._rx_events.put(
                    DaqEvent(time.time(), "reconnect_failed", None, 1, f"{type(exc).__name__}: {exc}")
                )
                delay = min(2 * delay, self.settings.reconnect_max_s)
                continue
            self._bus = bus
            self._owns_bus = True
            self.reconnects += 1
            self._rx_events.put(DaqEvent(time.time(), "reconnect", None, 1, f"after {delay:.2f} s backoff"))
            return self.settings.reconnect_initial_s
        return delay

    def _work_loop(self) -> None:
        """One wake-up per batch: when the receive thread paces the batches (its turn is
        ``batch_interval_s``), block for its next chunk (at most ``min(0.1, silence_timeout_s / 4)``:
        the silence check runs meanwhile); else sleep until ``batch_interval_s`` after the last batch
        and, when no chunk is waiting, block for the next one (at most 20 ms). Then take every chunk
        waiting (up to ``batch_size`` frames) and process them. Every chunk taken is
        processed before the silence check that follows (a node is never judged silent on frames
        already taken from the queue), and the check judges at the receive thread's last drain
        when the queue is empty (frames still waiting in the bus are not seen yet): a process
        starved of CPU does not make a node look silent (up to ``SILENCE_BEHIND_MAX`` timeouts
        behind the clock). A receive thread stuck in ``recv`` (no turn for a timeout while this
        thread ran on time) is judged by the clock a timeout behind: a node that stops is then
        reported within twice the timeout."""
        get = self.frames.get
        get_nowait = self.frames.get_nowait
        empty = self.frames.empty
        rx_events_empty = self._rx_events.empty
        batch_size = self.settings.batch_size
        proc = self.processor
        silence = self.settings.silence_timeout_s
        next_check = 0.0
        interval = self.settings.batch_interval_s
        idle_wait = min(0.1, silence / 4)  # paced: the longest wait for a chunk (the silence check's pace)
        sleep = time.sleep  # the pause (<= batch_interval_s): no Condition machinery per batch
        monotonic = time.monotonic
        last_batch = monotonic()
        seen_upto = last_batch  # every frame the bus held until then is processed (the silence check)
        starved_at = last_iter = last_batch  # this thread's last late turn (starved of CPU), its last turn
        late = 2 * (interval + idle_wait)  # a turn of the loop later than this: the process was starved
        behind_max = SILENCE_BEHIND_MAX * silence
        batch_end = self.on_batch_end
        while True:
            stopping = self._stop.is_set() and not self._rx.is_alive()
            # the receive thread paces the batches (a turn per batch): wake on its chunk, not on a timer
            paced = self._pace >= interval
            if not stopping and not paced:
                # let a batch gather for batch_interval_s (per-batch numpy work dominates small batches)
                wait = last_batch + interval - monotonic()
                if wait > 0:
                    if wait <= 0.1:
                        sleep(wait)
                    else:  # a long interval: stop is noticed meanwhile
                        self._stop.wait(wait)
            chunks = []
            n = 0
            if not stopping and empty():  # idle: wait for the next chunk, then take it now
                try:
                    c = get(timeout=idle_wait if paced else 0.02)
                    chunks.append(c)
                    n += len(c)
                except queue.Empty:
                    pass
            # the rest without an exception per batch (only this thread takes from the queue)
            while n < batch_size and not empty():
                c = get_nowait()
                chunks.append(c)
                n += len(c)
            self._got_frames += n
            if not rx_events_empty():
                self._drain_rx_events()
            if chunks:
                last_batch = monotonic()
                cols = chunk_columns(chunks)
                if self._recording is not None:
                    self._record(chunks)
                mono = monotonic()
                self._deliver(proc.process_columns(*cols, now=proc.host_now(self.clock(), mono), mono=mono))
            mono = monotonic()
            if mono - last_iter > late:
                starved_at = mono
            last_iter = mono
            now = proc.host_now(self.clock(), mono)
            if now >= next_check:
                # judged on what this thread has seen: up to the receive thread's last drain when
                # the queue is empty (read before the test)
                drained = self._rx_drained
                if empty():
                    seen_upto = drained
                # the receive thread stuck (no turn for a timeout while this thread ran on time):
                # judged by the clock, a timeout behind; else on what was seen, up to behind_max
                stuck = mono - self._rx_turn > silence and mono - starved_at > silence
                behind = min(max(0.0, mono - seen_upto), silence if stuck else behind_max)
                self._deliver(proc.check_silence(now - behind, silence))
                next_check = now + min(0.1, silence / 4)
            if batch_end is not None:
                batch_end()
            if stopping and not chunks:
                break
        self._deliver(proc.flush())
        self._drain_rx_events()
        if batch_end is not None:
            batch_end()
        if self._recording is not None:
            self._recording.stop()

    def _drain_rx_events(self) -> None:
        while True:
            try:
                self.processor.events.append(self._rx_events.get_nowait())
            except queue.Empty:
                return

    def _record(self, chunks) -> None:
        on = self._recording.on_message_received
        for chunk in chunks:
            for msg in chunk if isinstance(chunk, list) else chunk.messages():
                on(msg)

    def _deliver(self, blocks: list[SampleBlock]) -> None:
        for b in blocks:
            if self.on_block is not None:
                self.on_block(b)
            else:
                try:
                    self.blocks.put_nowait(b)
                except queue.Full:
                    self.blocks_dropped += 1
