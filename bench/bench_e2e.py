"""End-to-end benchmark of the logger: 4 wheels x 3 rosettes x 3 grids at 1 kHz on a python-can virtual bus.

    python bench/bench_e2e.py [--minutes 10] [--wheels 4] [--db PATH] [--bus virtual|udp_multicast]

Four simulated sensor nodes (one per wheel, ~3,110 frames/s each: three rosette frames per
sample, angle frames at 100 Hz, status at 10 Hz; 12,440 frames/s in all) publish a varied
drive (10-30 km/h, 400-900 N, traction and braking) paced to real time from a thread of this
process; the full ``itire run`` pipeline (:class:`itire.service.LoggerService`: DAQ reader,
segmentation, FRTM-fit per rosette, fusion, Kalman, alerts, batching SQLite writer) logs it.
Printed figures:

* frames lost: sent by the nodes minus received by the reader, plus the reader's queue drops,
  dropped sample blocks and missing samples (gaps) (target 0);
* CPU as % of one core over the measured window: the whole process, and the logger alone
  (the process minus the simulated nodes' publisher thread, from ``/proc/self/task``) (goal
  <= 30 % for 4 wheels);
* RSS growth from the end of the warm-up (first 20 % of the run, at least 20 s) to the end
  (goal <= 5 MB over 10 min);
* latency from a revolution's last sample to the commit of its row: the host time at which the
  writer's COMMIT of the row's batch returned (taken by the writer's ``on_commit`` hook; the
  stored ``write_batches.committed_s`` is taken at the start of that transaction, so it is a
  few ms early) minus ``revolutions.t_end_s`` (host-clock too: sample times are anchored to the
  bus timestamps), p50/p99 over the fused rows and over the sensors' rows (goal p99 <= 60 ms).
  The database is read only after the run, so the measurement adds no delay.
* python-can's own ``can.logger`` loop (``bus.recv(1)`` -> ``can.Logger(file.log)``, the loop of
  ``can/logger.py``) on the same virtual channel in the same run (a thread of this process, so
  it receives every frame the logger does), its CPU from its thread's clock, and the ratio of
  the logger's total CPU (main process without the publisher and this thread, plus the
  estimator process) to it (goal <= 1.5x); ``--no-can-logger`` leaves it out.

The frames are generated before the clock starts (about 10 s per simulated minute for four
wheels) and published chunk by chunk.

``--bus udp_multicast`` makes the measurement clean: the simulated nodes publish from **another
process** on python-can's ``udp_multicast`` bus, and ``can.logger`` runs in a third process, so
the logger's process has its GIL and its CPU to itself (with ``--bus virtual``, the default, the
publisher is a thread of the logger's process, ~25 % of a core under its GIL, and a late
publisher shows up in the latency). The logger reads that bus through ``bus.recv`` exactly as
it would ``can0`` (a socket, one ``recvmsg`` per frame, kernel timestamps), so its DAQ costs
what a socket-based interface costs per frame, and so does ``can.logger``'s. The traffic stays
on this host: the benchmark re-executes itself in a private network namespace (``unshare -n``,
root) holding only ``lo``, with the multicast route on ``lo`` and a hop limit of 0
(``--no-netns`` when already inside one).
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import resource
import shutil
import sqlite3
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can  # noqa: E402
from bench_daq_ingest import logger_loop as can_logger_loop  # noqa: E402  (python-can's can.logger loop)

from itire.config import config_from_dict  # noqa: E402
from itire.daq.reader import bus_socket, enlarge_receive_buffer  # noqa: E402
from itire.records import SampleBlock  # noqa: E402
from itire.service import LoggerService, ServiceOptions  # noqa: E402
from itire.service.estimation import ProcessBackend  # noqa: E402
from itire.simulator.generate import simulate  # noqa: E402
from itire.simulator.node import FrameSet, node_frames, publish  # noqa: E402
from itire.simulator.scenario import scenario_from_dict  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")
#: python-can's default IPv4 multicast group, a port of our own; hop limit 0: never off this host
UDP_BUS = {"interface": "udp_multicast", "channel": "239.74.163.2", "port": 43113, "hop_limit": 0}
NETNS_ENV = "ITIRE_BENCH_NETNS"
MARK_EVERY_S = 1.0  # CPU/RSS marks while the drive runs


def drive(
    minutes: float, wheel: int, sample_rate_hz: float = 1000.0, speed_kmh: tuple[float, float] = (10.0, 30.0)
) -> dict:
    """A varied drive lasting about ``minutes`` (segments of 20 revolutions at speeds drawn from
    ``speed_kmh``)."""
    rng = np.random.default_rng(100 + wheel)
    segs, t = [], 0.0
    while t < minutes * 60.0:
        v = float(rng.uniform(*speed_kmh))
        fz = float(rng.uniform(400.0, 900.0))
        slip = float(rng.choice([0.0, 0.02, -0.03]))
        segs.append({"revolutions": 20, "fz_n": round(fz), "speed_kmh": round(v, 1), "slip_ratio": slip})
        t += 20 * 2 * math.pi * 0.23 / (v / 3.6)
    return {
        "name": f"bench-w{wheel + 1}",
        "sample_rate_hz": float(sample_rate_hz),
        "measurement": {"ideal": False, "noise_ue_rms": 3.0, "offset_ue": 40.0},
        "segments": segs,
    }


def merged_frames(
    minutes: float,
    wheels: int,
    sample_rate_hz: float = 1000.0,
    fd: bool = False,
    speed_kmh: tuple[float, float] = (10.0, 30.0),
) -> FrameSet:
    """Every node's frames of :func:`drive` (classical, or FD: 3 instants per frame), in time order."""
    sets = []
    for w in range(wheels):
        sc = scenario_from_dict(drive(minutes, w, sample_rate_hz, speed_kmh), f"bench w{w + 1}")
        res = simulate(sc, seed=w)
        fr = node_frames(res, node=w, fd=fd)
        keep = fr.t <= minutes * 60.0
        sets.append(FrameSet(fr.t[keep], fr.ids[keep], fr.data[keep], fr.dlc[keep]))
        del res
    t = np.concatenate([s.t for s in sets])
    order = np.argsort(t, kind="stable")
    return FrameSet(
        t[order],
        np.concatenate([s.ids for s in sets])[order],
        np.concatenate([s.data for s in sets])[order],
        np.concatenate([s.dlc for s in sets])[order],
    )


DIRECT_SENDS = "(the DAQ worker's direct sends)"  # not a thread: its CPU inside try_send_many


def thread_cpu_s(tid: int) -> float:
    try:
        f = Path(f"/proc/self/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(f[11]) + int(f[12])) / TICK  # utime, stime


def pid_cpu_s(pid: int | None) -> float:
    """CPU seconds of another process (the estimator child), 0 when unknown."""
    if pid is None:
        return 0.0
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(f[11]) + int(f[12])) / TICK


def threads_cpu_s() -> dict[str, float]:
    """CPU seconds of each live thread of this process, by thread name."""
    return {t.name: thread_cpu_s(t.native_id) for t in threading.enumerate() if t.native_id is not None}


def process_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def rss_mb(pid: int | str = "self") -> float:
    try:
        return int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * PAGE / 2**20
    except OSError:
        return 0.0


class Publisher(threading.Thread):
    def __init__(self, bus, frames: FrameSet, chunk_s: float = 2.0) -> None:
        super().__init__(name="bench-nodes", daemon=True)
        self.bus, self.frames, self.chunk_s = bus, frames, chunk_s
        self.sent = 0
        self.late_max_s = 0.0  # the most a frame went out after its due time (the nodes fell behind)
        self.tid: int | None = None
        self.started = threading.Event()
        self.done = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        self.tid = threading.get_native_id()
        self.started.set()
        fr = self.frames
        try:
            t0 = time.perf_counter()
            edges = np.searchsorted(fr.t, np.arange(fr.t[0], fr.t[-1] + self.chunk_s, self.chunk_s))
            for a, b in zip(edges[:-1], edges[1:], strict=True):
                if b <= a:
                    continue
                part = FrameSet(fr.t[a:b], fr.ids[a:b], fr.data[a:b], fr.dlc[a:b])
                # keep the pacing continuous across chunks: wait for the chunk's first frame
                due = t0 + (fr.t[a] - fr.t[0])
                while (ahead := due - time.perf_counter()) > 0:
                    time.sleep(ahead)
                st = publish(self.bus, part, paced=True)
                self.sent += st.frames
                self.late_max_s = max(self.late_max_s, st.late_max_s)
        except BaseException as exc:
            self.error = exc
        finally:
            self.done.set()

    def finished(self) -> bool:
        return self.done.is_set()

    def cpu_s(self) -> float:
        return thread_cpu_s(self.tid)

    def close(self) -> None:
        self.bus.shutdown()


class RemoteNodes:
    """The :func:`nodes_process` seen from the logger's process (the :class:`Publisher` interface)."""

    name = "bench-nodes"

    def __init__(self, proc, conn) -> None:
        self.proc, self.conn = proc, conn
        self.sent, self.late_max_s, self.error, self.nice = 0, 0.0, None, 0
        self.started, self._done = threading.Event(), False

    def start(self) -> None:
        self.conn.send("go")
        self.started.set()

    def finished(self) -> bool:
        """Polled by the main loop every tick: no thread of ours waits in the logger's process."""
        if not self._done and (self.conn.poll() or not self.proc.is_alive()):
            try:
                self.sent, self.late_max_s, err, self.nice = self.conn.recv()
                self.error = None if err is None else RuntimeError(f"simulated nodes: {err}")
            except EOFError:
                self.error = RuntimeError(f"the simulated nodes' process died (exit {self.proc.exitcode})")
            self._done = True
        return self._done

    def cpu_s(self) -> float:
        return pid_cpu_s(self.proc.pid)

    def close(self) -> None:
        self.proc.join(10)


def udp_bus(rcvbuf: int = 0, receive: bool = True):
    """A ``udp_multicast`` bus: with a ``rcvbuf``-byte kernel receive buffer (``SO_RCVBUFFORCE``,
    root), or, ``receive=False``, one that receives nothing (the nodes' own bus: it left the
    group, so the kernel does not queue, and count as dropped, every frame for a socket no one
    reads)."""
    import socket

    bus = can.Bus(**UDP_BUS)
    sock = bus_socket(bus)
    enlarge_receive_buffer(bus, rcvbuf)
    if not receive:
        group = socket.inet_aton(UDP_BUS["channel"]) + socket.inet_aton("0.0.0.0")
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_DROP_MEMBERSHIP, group)
        sock.setsockopt(socket.IPPROTO_IP, getattr(socket, "IP_MULTICAST_ALL", 49), 0)
    return bus


def nodes_process(frames_path: str, conn, nice: int = 0) -> None:
    """The simulated sensor nodes in a process of their own (``--bus udp_multicast``): load the
    frames, open the bus, say ready, wait for go, publish paced; send back what was sent, how
    late it ran and the niceness it ran at. ``nice`` < 0 (root): the nodes stand for hardware,
    which is never late; on a machine whose run queue is longer than its cores they would be."""
    if nice:
        try:
            os.nice(nice)
        except OSError:
            pass
    with np.load(frames_path) as z:
        frames = FrameSet(z["t"], z["ids"], z["data"], z["dlc"])
    bus = udp_bus(receive=False)
    try:
        conn.send("ready")
        conn.recv()  # go
        pub = Publisher(bus, frames)
        pub.run()
        conn.send((pub.sent, pub.late_max_s, None if pub.error is None else repr(pub.error), os.nice(0)))
    finally:
        bus.shutdown()


def can_logger_process(path: str, rcvbuf: int, stop, conn) -> None:
    """python-can's ``can.logger`` loop in a process of its own on the udp_multicast bus, with the
    same kernel receive buffer the logger's bus gets (``daq.socket_rcvbuf_bytes``)."""
    bus = udp_bus(rcvbuf)
    count = [0]
    conn.send("ready")
    try:
        can_logger_loop(bus, path, stop, count)
    finally:
        conn.send(count[0])
        bus.shutdown()


def udp_drops() -> dict[str, int]:
    """This network namespace's UDP counters (``/proc/net/snmp``): datagrams the kernel dropped
    because a socket's receive buffer was full, and all receive errors."""
    try:
        text = Path("/proc/net/snmp").read_text().splitlines()
        lines = [ln.split() for ln in text if ln.startswith("Udp:")]
        row = dict(zip(lines[0][1:], map(int, lines[1][1:]), strict=True))
    except (OSError, IndexError, ValueError):
        return {}
    return {"RcvbufErrors": row.get("RcvbufErrors", 0), "InErrors": row.get("InErrors", 0)}


def reexec_in_netns() -> int:
    """Run this benchmark again inside a private network namespace holding only ``lo`` with the
    multicast route (the udp_multicast traffic cannot leave it); its exit code."""
    import subprocess

    if shutil.which("unshare") is None or shutil.which("ip") is None:
        print("bench_e2e: --bus udp_multicast needs unshare(1), ip(8) and root", file=sys.stderr)
        return 2
    setup = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo"
    cmd = ["unshare", "--net", "--", "sh", "-c", f'{setup} && exec "$0" "$@"', sys.executable, *sys.argv]
    env = {**os.environ, NETNS_ENV: "1"}
    try:
        return subprocess.call(cmd, env=env)
    except OSError as exc:
        print(f"bench_e2e: cannot start a network namespace: {exc}", file=sys.stderr)
        return 2


def percentiles(x: list[float]) -> str:
    if not x:
        return "n/a"
    a = np.asarray(x) * 1000.0
    return f"p50 {np.percentile(a, 50):.1f} ms, p99 {np.percentile(a, 99):.1f} ms, max {a.max():.1f} ms (n={a.size})"  # noqa: E501


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--wheels", type=int, default=4, choices=(1, 2, 3, 4))
    ap.add_argument("--db", type=Path, help="SQLite file (default: a temporary one)")
    ap.add_argument("--batch-interval", type=float, default=0.05, help="daq.batch_interval_s (default 0.05)")
    ap.add_argument("--reorder-window", type=int, default=32, help="daq.reorder_window, samples (default 32)")
    ap.add_argument("--no-can-logger", action="store_true", help="without python-can's can.logger beside it")
    ap.add_argument("--no-lateral", action="store_true", help="estimator.lateral: false (no Fy/Mz pass)")
    ap.add_argument(
        "--no-close-early", action="store_true", help="estimator.close_early: false (the rule before)"
    )
    ap.add_argument(
        "--workers", type=int, default=1, choices=(0, 1, 2, 3, 4), help="estimator.workers (default 1)"
    )
    ap.add_argument("--forwarding-thread", action="store_true",
                    help="every batch via the service's queue and the forwarding thread (no direct send "
                    "by the DAQ worker)")  # fmt: skip
    ap.add_argument("--bus", choices=("virtual", "udp_multicast"), default="virtual",
                    help="virtual: the nodes and can.logger are threads of this process (default); "
                    "udp_multicast: each in a process of its own (a clean measurement)")  # fmt: skip
    ap.add_argument("--nodes-nice", type=int, default=-10,
                    help="udp_multicast: the nodes' niceness increment (root; default -10)")  # fmt: skip
    ap.add_argument("--no-netns", action="store_true",
                    help="with --bus udp_multicast: do not re-execute in a private netns")  # fmt: skip
    args = ap.parse_args()
    udp = args.bus == "udp_multicast"
    if udp and not args.no_netns and os.environ.get(NETNS_ENV) != "1":
        return reexec_in_netns()

    print(f"bench_e2e: generating {args.minutes:g} min of {args.wheels} sensor nodes ...", flush=True)
    tg = time.perf_counter()
    frames = merged_frames(args.minutes, args.wheels)
    frames_mb = sum(a.nbytes for a in (frames.t, frames.ids, frames.data, frames.dlc)) / 2**20
    print(
        f"  {len(frames)} frames ({len(frames) / (args.minutes * 60):.0f}/s) in {time.perf_counter() - tg:.0f} s"  # noqa: E501
    )

    tmp = tempfile.mkdtemp(prefix="itire-bench-")
    db = args.db or Path(tmp) / "bench.db"
    cfg_wheels = [{"name": f"w{i + 1}", "node": i} for i in range(args.wheels)]
    cfg = config_from_dict(
        {
            "bus": dict(UDP_BUS) if udp else {"interface": "virtual", "channel": "itire-bench"},
            "wheels": cfg_wheels,
            "storage": {"database": str(db)},
            "daq": {"batch_interval_s": args.batch_interval, "reorder_window": args.reorder_window},
            "estimator": {
                "workers": args.workers,
                **({"lateral": False} if args.no_lateral else {}),
                **({"close_early": False} if args.no_close_early else {}),
            },
        },
        source="bench_e2e",
    )
    kwargs = cfg.bus.bus_kwargs()
    rcvbuf = cfg.daq.socket_rcvbuf_bytes
    factory = (lambda: udp_bus(rcvbuf)) if udp else (lambda: can.Bus(**kwargs))
    opts = ServiceOptions(status_path=Path(tmp) / "status.json", direct_send=not args.forwarding_thread)
    svc = LoggerService(cfg, bus_factory=factory, options=opts)
    # latency decomposition: when each block was queued for the estimator (DAQ worker thread) and
    # when each revolution's group came back from it (output thread); instance attributes set
    # before start(), which hands these bound methods to the reader and the backend. The records
    # are arrays allocated and written (so resident) before the clock starts: the RSS growth
    # measured is the logger's, not this bookkeeping's
    span_s = float(frames.t[-1] - frames.t[0]) + 60.0
    names = [w["name"] for w in cfg_wheels]
    cap_b = int(span_s / min(args.batch_interval, 0.025) * 3) + 1000
    blk = {w: (np.full((cap_b, 2), np.nan), [0]) for w in names}  # (last sample time, host time)
    back_at = {w: np.full(int(span_s * 40) + 1000, np.nan) for w in names}  # by revolution index
    # when the forwarding thread took each block off the service's queue, and the send_many holding
    # it began and returned (the pipe write); when its child process was done with the message
    # before, received the command list holding the block and sent the answer
    took = {w: (np.full(cap_b, np.nan), [0]) for w in names}
    sent = {w: (np.full((cap_b, 3), np.nan), [0]) for w in names}  # t0, t1, the child's message number
    child_at = {w: np.full((int(span_s * 40) + 1000, 4), np.nan) for w in names}
    msgs: dict[int, int] = defaultdict(int)  # messages written to each child
    commit_at = np.full(int(span_s * 400) + 1000, np.nan)  # host time after the COMMIT, by batch seq
    on_block, handle = svc._on_block, svc._handle

    def timed_block(block) -> None:
        a, n = blk[block.wheel]
        if n[0] < len(a):
            a[n[0]] = (block.time_s[-1], time.time())
            n[0] += 1
        on_block(block)

    def timed_handle(kind: str, obj) -> None:
        if kind == "result" and 0 <= obj.revolution < len(back_at[obj.wheel]):
            back_at[obj.wheel][obj.revolution] = time.time()
            ct = tuple(getattr(svc.backend, "child_times", ()))
            child_at[obj.wheel][obj.revolution] = ct if len(ct) == 4 else (math.nan,) * 4
        handle(kind, obj)

    class TimedQueue(type(svc._queue)):
        """The service's queue, noting when the forwarding thread takes each block (its get)."""

        def _get(self):
            item = super()._get()
            if isinstance(item, SampleBlock) and item.wheel in took:
                a, n = took[item.wheel]
                if n[0] < len(a):
                    a[n[0]] = time.time()
                    n[0] += 1
            return item

    svc._queue = TimedQueue(maxsize=svc._queue.maxsize)
    backend_cls = ProcessBackend if cfg.estimator.get("workers", 1) else None
    send_many0 = backend_cls.send_many if backend_cls is not None else None
    try_send0 = backend_cls.try_send_many if backend_cls is not None else None
    send_cpu = [0.0]

    def note_sent(self, commands, t0: float, t1: float, direct: bool) -> None:
        to = [self._child_of(kind, obj) for kind, obj in commands]
        for j in range(len(self._down)) if None in to else set(to):
            msgs[j] += 1  # the message send_many / try_send_many wrote to child j
        for (kind, obj), j in zip(commands, to, strict=True):
            if kind == "block" and obj.wheel in sent:
                a, n = sent[obj.wheel]
                if n[0] < len(a):
                    a[n[0]] = (t0, t1, msgs[j])
                    n[0] += 1
                if direct:  # the DAQ worker's own send at its batch's end: "taken" as it began
                    a, n = took[obj.wheel]
                    if n[0] < len(a):
                        a[n[0]] = t0
                        n[0] += 1

    def timed_send_many(self, commands) -> None:
        t0 = time.time()
        send_many0(self, commands)
        note_sent(self, commands, t0, time.time(), False)

    def timed_try_send(self, commands) -> bool:
        t0, c0 = time.time(), time.thread_time()
        ok = try_send0(self, commands)
        send_cpu[0] += time.thread_time() - c0  # the DAQ worker's CPU in its sends (refused ones too)
        if ok:
            note_sent(self, commands, t0, time.time(), True)
        return ok

    if backend_cls is not None:
        backend_cls.send_many = timed_send_many
        backend_cls.try_send_many = timed_try_send

    def on_commit(seq: int, _n: int) -> None:
        if 0 <= seq < len(commit_at):
            commit_at[seq] = time.time()

    svc._on_block, svc._handle = timed_block, timed_handle
    svc.start()
    svc.writer.on_commit = on_commit
    lstop, lcount, lthread, lproc = threading.Event(), [0], None, None
    ctx = mp.get_context("spawn")
    if not args.no_can_logger and udp:
        lstop = ctx.Event()
        lconn, lchild = ctx.Pipe()
        largs = (f"{tmp}/can_logger.log", cfg.daq.socket_rcvbuf_bytes, lstop, lchild)
        lproc = ctx.Process(target=can_logger_process, args=largs, name="can.logger", daemon=True)
        lproc.start()
        lconn.recv()  # its bus is open
    elif not args.no_can_logger:
        lbus = can.Bus(**kwargs)
        largs = (lbus, f"{tmp}/can_logger.log", lstop, lcount)
        lthread = threading.Thread(target=can_logger_loop, args=largs, name="can.logger", daemon=True)
        lthread.start()
    if udp:
        fpath = f"{tmp}/frames.npz"
        np.savez(fpath, t=frames.t, ids=frames.ids, data=frames.data, dlc=frames.dlc)
        pconn, pchild = ctx.Pipe()
        nargs = (fpath, pchild, args.nodes_nice)
        pproc = ctx.Process(target=nodes_process, args=nargs, name="bench-nodes", daemon=True)
        pproc.start()
        if not pconn.poll(120) or pconn.recv() != "ready":  # frames loaded, bus open
            raise RuntimeError("the simulated nodes' process did not start")
        pub = RemoteNodes(pproc, pconn)
    else:
        pub = Publisher(can.Bus(**kwargs), frames)
    duration = float(frames.t[-1] - frames.t[0])
    if udp:  # the nodes' process holds its own copy
        del frames
    warm = max(20.0, 0.2 * duration)
    marks: dict[str, tuple[float, float, float, float]] = {}
    threads_at: dict[str, dict[str, float]] = {}
    child_rss = [0.0]

    def mark(name: str, now: float) -> None:
        rss_child = sum(rss_mb(c) for c in children)
        marks[name] = (now, process_cpu_s(), pub.cpu_s(), rss_mb() + rss_child,
                       sum(pid_cpu_s(c) for c in children),
                       time.time(), getattr(svc.backend, "stage_cpu_s", 0.0),
                       pid_cpu_s(lproc.pid) if lproc is not None else 0.0)  # fmt: skip
        threads_at[name] = threads_cpu_s()
        threads_at[name][DIRECT_SENDS] = send_cpu[0]
        child_rss[0] = rss_child

    def until() -> bool:
        now = time.perf_counter()
        if "warm" not in marks and now - t_start >= warm:
            mark("warm", now)
        # the publisher's thread CPU is read from /proc while it runs: a mark taken as it ended
        # (its /proc entry gone, read as 0) would count its CPU as the logger's
        # (a mark reads /proc for every thread: ~1 s apart, not every tick of the service's main
        # loop, whose thread it runs on: the bookkeeping is not charged to the logger)
        last_mark = marks["pub_last"][0] if "pub_last" in marks else -math.inf
        if now - last_mark >= MARK_EVERY_S and not pub.finished() and pub.cpu_s() > 0.0:
            mark("pub_last", now)
            if marks["pub_last"][2] == 0.0 and "pub_prev" in marks:
                marks["pub_last"], threads_at["pub_last"] = marks["pub_prev"], threads_at["pub_prev"]
            else:
                marks["pub_prev"], threads_at["pub_prev"] = marks["pub_last"], threads_at["pub_last"]
        return pub.finished()

    children: list[int] = []
    if getattr(svc.backend, "process", False):
        children = getattr(svc.backend, "pids", None) or [svc.backend.proc.pid]
    drops0 = udp_drops() if udp else {}
    t_start = time.perf_counter()
    cpu0 = process_cpu_s()
    pub.start()
    pub.started.wait()
    code = svc.run(until=until)
    t_end = time.perf_counter()
    # CPU and RSS at the publisher's last tick (before the stop flush), read while everything ran
    last = marks["pub_last"]
    t_last, cpu1, pcpu1, rss1, ccpu1, epoch_last, stage1, lcpu1 = last
    pub.close()
    if lthread is not None:
        lstop.set()
        lthread.join(5)
        lbus.shutdown()
    if lproc is not None:
        lstop.set()
        lcount[0] = lconn.recv() if lconn.poll(10) else 0
        lproc.join(10)
    if pub.error:
        raise pub.error
    counters = svc.reader.counters()
    ws = svc.writer.status()

    con = sqlite3.connect(db)
    q = "SELECT t_end_s, batch FROM revolutions WHERE session_id = ? AND channel {}"
    sid = svc.session_id

    def committed(b) -> float:
        return float(commit_at[b]) if b is not None and 0 <= b < len(commit_at) else math.nan

    def latencies(cond: str) -> list[tuple[float, float]]:
        rows = con.execute(q.format(cond), (sid,))
        return [(t, committed(b) - t) for t, b in rows if math.isfinite(committed(b))]

    # fused rows: last sample -> its block queued -> the group back from the estimator -> committed
    # (t_end, daq, estimation, storage, pipe down, child, pipe up,
    #  down: queue wait, taken -> send_many, the pipe write, child busy before, the child's wake-up)
    parts: list[tuple[float, ...]] = []
    rows = con.execute("SELECT wheel, revolution, t_end_s, batch FROM revolutions WHERE session_id = ? "
                       "AND channel = 'fused'", (sid,))  # fmt: skip
    for wheel, rev, te, b in rows:
        bt = blk[wheel][0][: blk[wheel][1][0]] if wheel in blk else None
        back = back_at[wheel][rev] if wheel in back_at and 0 <= rev < len(back_at[wheel]) else math.nan
        if bt is None or not (math.isfinite(back) and math.isfinite(committed(b))):
            continue
        k = int(np.searchsorted(bt[:, 0], te - 1e-9))  # the first block holding the last sample
        if k < len(bt):
            c_idle, c_got, c_sent, seq = child_at[wheel][rev]
            tk = took[wheel][0][k] if k < took[wheel][1][0] else math.nan
            sw, nw = sent[wheel][0], sent[wheel][1][0]
            s0, s1 = sw[k, :2] if k < nw else (math.nan, math.nan)
            # the block that completed the revolution: the wheel's block in the message the child
            # answered with it (a later one than k when the end crossing's sample came in the next
            # block); by the message number, not by time (a child behind gets later blocks sent
            # before it reads the one that completed the revolution)
            kc = k
            if k < nw and math.isfinite(seq):
                j = int(np.searchsorted(sw[:nw, 2], seq, side="right")) - 1
                if j >= k and sw[j, 2] == seq:
                    kc = j
            sc = sw[kc, 1] if kc < nw else s1
            parts.append((te, bt[k, 1] - te, back - bt[k, 1], committed(b) - back,
                          c_got - bt[k, 1], c_sent - c_got, back - c_sent,
                          tk - bt[k, 1], s0 - tk, s1 - s0, sc - s1, max(0.0, c_idle - sc),
                          c_got - max(c_idle, sc)))  # fmt: skip
    lat_f = latencies("= 'fused'")
    lat_s = latencies("LIKE 'r%'")
    n_fused = con.execute("SELECT COUNT(*) FROM revolutions WHERE channel='fused'").fetchone()[0]
    con.close()

    wall = t_end - t_start
    received = counters["frames_received"]
    missing = sum(v for k, v in counters.items() if k.endswith(".missing_samples"))
    lost = (pub.sent - received) + counters["queue_dropped"] + svc.blocks_dropped
    mw = marks.get("warm")
    rev_in_window = sum(1 for t, _ in lat_f if mw is not None and mw[5] <= t <= epoch_last)
    print(
        f"\nbench_e2e: {args.wheels} wheels x 3 rosettes x 3 grids at 1 kHz, {wall:.0f} s measured (exit {code})"  # noqa: E501
    )
    print(f"  frames sent {pub.sent}, received {received} ({received / wall:.0f}/s); "
          f"lost {lost} (+ queue drops {counters['queue_dropped']}, blocks dropped {svc.blocks_dropped}); "
          f"missing samples {missing}")  # fmt: skip
    if udp:
        d1 = udp_drops()
        print(f"  kernel UDP drops in the run (the logger's and can.logger's sockets, {rcvbuf >> 20} MB "
              "receive buffers each): "
              + ", ".join(f"{k} {d1[k] - drops0.get(k, 0)}" for k in d1))  # fmt: skip
    print(f"  revolutions estimated {svc.results} (fused rows {n_fused}), rows committed {ws.committed_revolutions}, "  # noqa: E501
          f"writer dropped {ws.dropped}, estimate errors {svc.backend.estimate_errors}")  # fmt: skip
    if hasattr(svc.backend, "messages_up"):  # the pipes' and the writer's count, whole run
        revs = max(1, n_fused)
        print(f"  pipe messages down {svc.backend.messages_down} ({svc.backend.messages_down / wall:.1f}/s; "
              f"{svc.backend.messages_direct} sent by the DAQ worker, the rest by the forwarding thread), "
              f"up {svc.backend.messages_up} ({svc.backend.messages_up / revs:.2f} a wheel revolution); "
              f"writer transactions {ws.committed_batches} ({ws.committed_batches / revs:.2f} a wheel "
              "revolution)")  # fmt: skip
    total = 100.0 * (cpu1 - cpu0) / (t_last - t_start)
    if mw is not None:
        span = t_last - mw[0]
        proc_w = 100.0 * (cpu1 - mw[1]) / span
        pub_w = 100.0 * (pcpu1 - mw[2]) / span
        child_w = 100.0 * (ccpu1 - mw[4]) / span
        t0s, t1s = threads_at["warm"], threads_at["pub_last"]
        if udp:  # the nodes and can.logger ran in processes of their own
            cl_w = 100.0 * (lcpu1 - mw[7]) / span
            main_w = proc_w
        else:
            cl_w = 100.0 * (t1s.get("can.logger", 0.0) - t0s.get("can.logger", 0.0)) / span
            main_w = proc_w - pub_w - cl_w
        logger = main_w + child_w
        where = f"(a process of its own, nice {pub.nice})" if udp else "(a thread of the logger's process)"
        print(f"  CPU (% of one core) after warm-up: logger {logger:.1f} % (main process {main_w:.1f} % + "  # noqa: E501
              f"estimator process {child_w:.1f} %); simulated nodes' publisher {pub_w:.1f} % {where}")  # fmt: skip  # noqa: E501
        if lthread is not None or lproc is not None:
            print(f"  python-can can.logger on the same stream: {cl_w:.1f} % of a core ({lcount[0]} frames); "
                  f"logger / can.logger = {logger / cl_w:.2f}x (goal <= 1.5x)")  # fmt: skip
        threads = [k for k in t1s if k not in (pub.name, DIRECT_SENDS)]
        per = sorted(((100.0 * (t1s[k] - t0s.get(k, 0.0)) / span, k) for k in threads), reverse=True)
        print("  main process by thread: " + ", ".join(f"{k} {v:.1f} %" for v, k in per if v >= 0.05))
        th = {k: 100.0 * (t1s[k] - t0s.get(k, 0.0)) / span for k in t1s}
        daq = sum(v for k, v in th.items() if k.startswith("itire-daq"))
        direct = th.get(DIRECT_SENDS, 0.0)
        fwd = th.get("itire-estimation", 0.0) + th.get("itire-estimation-out", 0.0)
        store = sum(v for k, v in th.items() if k.startswith("storage-writer"))
        rest = main_w - daq - fwd - store
        stage_w = 100.0 * (stage1 - mw[6]) / span
        per_rev = 1000.0 * (ccpu1 - mw[4]) / max(1, rev_in_window)
        est_w = child_w + fwd
        print(f"  logger by stage: DAQ (rx + worker) {daq:.1f} % (of which the worker's direct sends "
              f"{direct:.1f} %); estimation {est_w:.1f} % (estimator "
              f"process {child_w:.1f} %: in the stage {stage_w:.1f} %, pipes/wake-ups/interpreter "
              f"{child_w - stage_w:.1f} %; forwarding + output threads {fwd:.1f} %); storage writer "
              f"{store:.1f} %; service main thread and the rest {rest:.1f} %")  # fmt: skip
        if (lthread is not None or lproc is not None) and cl_w > 0:
            print(f"  as multiples of can.logger: DAQ {daq / cl_w:.2f}x + estimation {est_w / cl_w:.2f}x "
                  f"+ storage {store / cl_w:.2f}x + rest {rest / cl_w:.2f}x = {logger / cl_w:.2f}x; "
                  f"estimator process {per_rev:.1f} ms of CPU per wheel revolution")  # fmt: skip
        print(f"  RSS (main + estimator process): {mw[3]:.1f} MB after warm-up ({warm:.0f} s) -> {rss1:.1f} MB at the "  # noqa: E501
              f"end of the drive: growth {rss1 - mw[3]:+.1f} MB (the main process holds the simulated "
              f"nodes' {0 if udp else frames_mb:.0f} MB of frames; estimator process {child_rss[0]:.0f} MB)")  # fmt: skip  # noqa: E501
        w0, w1 = mw[5], epoch_last
        steady_f = [x for t, x in lat_f if w0 <= t <= w1]
        steady_s = [x for t, x in lat_s if w0 <= t <= w1]
        print(f"  latency last sample -> committed row, after warm-up: fused {percentiles(steady_f)}")
        print(f"                                                      sensors {percentiles(steady_s)}")
        steady_p = np.array([p[1:] for p in parts if w0 <= p[0] <= w1]) * 1000.0
        if len(steady_p):
            pct = np.percentile(steady_p, [50, 99], axis=0)

            def by_part(start: int, names: tuple[str, ...]) -> str:
                return ", ".join(
                    f"{name} p50 {pct[0, start + i]:.1f} / p99 {pct[1, start + i]:.1f} ms"
                    for i, name in enumerate(names)
                )

            q = by_part(0, ("DAQ (last sample -> block queued)",
                            "estimation (queue, segmentation, fits, pipes)",
                            "storage (wake-up, transaction)"))  # fmt: skip
            print(f"  fused latency by part, after warm-up: {q}")
            if np.isfinite(pct[:, 3:]).all():
                q = by_part(3, ("down (the DAQ worker's send or the queue and forwarding thread, pipe)",
                                "in the estimator process (fits, the batch's other work)",
                                "up (pipe, output thread)"))  # fmt: skip
                print(f"  the estimation part: {q}")
            if np.isfinite(pct[:, 6:]).all():
                q = by_part(6, ("handed on -> taken (forwarding thread, or the DAQ worker's batch end)",
                                "taken -> send", "send (pickle, pipe write)",
                                "the next block (the end crossing's sample in it)",
                                "the child busy with the message before",
                                "the child's wake-up (pipe, recv, unpickle)"))  # fmt: skip
                print(f"  the down hop: {q}")
                d = steady_p[:, 6:]
                top = np.argmax(d, axis=1)[steady_p[:, 3] >= pct[1, 3]]
                counts = np.bincount(top, minlength=6)
                print(
                    "  the down hop's slowest 1 % (>= its p99), the part that dominated each: "
                    + ", ".join(f"{c}" for c in counts)
                    + " (in the order above)"
                )
        if pub.late_max_s > 0.05:  # sample times follow the nodes' 1 kHz counters, not the late sends
            print(
                f"  NOTE: the simulated nodes fell behind real time (a frame up to {pub.late_max_s:.2f} s "
                "late; the machine is overloaded): the latencies above include that lag (the sample times "
                "follow the nodes' counters, re-anchored slowly), mostly in the DAQ part"
            )
    else:
        print(f"  CPU (% of one core), whole run: process {total:.1f} % (run shorter than the warm-up)")
    print(
        f"  latency, whole run incl. start-up and the stop flush: fused {percentiles([x for _, x in lat_f])}"
    )
    print(f"  database {db}")
    return 0 if code == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
