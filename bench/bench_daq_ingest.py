"""Ingest from python-can's in-process virtual bus: sustained rate, loss, CPU per frame (prints figures).

    python bench/bench_daq_ingest.py [--seconds 60] [--rate 27000] [--side-seconds 10] [--side-rate 27000]

Phase 1: a sender thread publishes ``--nodes`` simulated sensor nodes (3 strain frames per
sample + an angle frame every 10 samples) paced at ``--rate`` frames/s for ``--seconds``; the
itire :class:`itire.daq.reader.Reader` (receive thread + worker: decode, assembly, conversion)
receives them. Zero loss = every sample of every wheel out, no gap, nothing dropped.

Phase 2 (same run): the same kind of stream at ``--side-rate`` is received by the itire reader
*and* by python-can's own ``can.logger`` loop (``bus.recv(1)`` -> ``can.Logger(file.log)``,
copied from ``can/logger.py:main``) on the same virtual channel, side by side; the CPU time of
each receiving thread (``pthread_getcpuclockid``) divided by its frames gives CPU per frame.

Everything is one Python process (the virtual bus is in-process), so all threads share the
GIL; the sender's own cost (python-can deep-copies every frame per receiver) is printed too.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path

import can
import numpy as np
import yaml

from itire.config import config_from_dict
from itire.daq.codec import default_contract
from itire.daq.reader import Reader

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "itire.yaml"


def make_config(nodes: int, queue_size: int, batch_interval_s: float | None = None):
    d = yaml.safe_load(EXAMPLE.read_text())
    if batch_interval_s is not None:
        d["daq"]["batch_interval_s"] = batch_interval_s
    base = d["wheels"][0]
    d["wheels"] = [{**base, "name": f"w{n + 1}", "node": n} for n in range(nodes)]
    d["daq"]["queue_size"] = queue_size
    return config_from_dict(d, source="bench", base_dir=EXAMPLE.parent)


def thread_cpu(t: threading.Thread) -> float:
    return time.clock_gettime(time.pthread_getcpuclockid(t.ident))


def thread_switches(t: threading.Thread | None) -> tuple[int, int]:
    """A thread's voluntary and involuntary context switches so far (``/proc/self/task/TID/status``;
    (0, 0) where there is none)."""
    if t is None or t.native_id is None:
        return 0, 0
    try:
        text = Path(f"/proc/self/task/{t.native_id}/status").read_text()
    except OSError:
        return 0, 0
    got = dict(line.split(":", 1) for line in text.splitlines() if "ctxt_switches" in line)
    return int(got.get("voluntary_ctxt_switches", 0)), int(got.get("nonvoluntary_ctxt_switches", 0))


class Sender(threading.Thread):
    """Paced sender of ``nodes`` nodes; frames generated per 50 ms chunk (counters keep counting)."""

    def __init__(self, channel: str, nodes: int, rate: float, seconds: float) -> None:
        super().__init__(name="bench-sender", daemon=True)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.nodes, self.rate, self.seconds = nodes, rate, seconds
        self.contract = default_contract()
        self.frames_per_sample = 3 + 0.1  # strain + an angle frame every 10 samples
        self.sample_rate = rate / (nodes * self.frames_per_sample)
        self.sent = 0
        self.samples = 0
        self.late_max = 0.0

    def _chunk(self, first: int, n: int) -> list[can.Message]:
        c = self.contract
        j = first + np.arange(n)
        t = j / self.sample_rate
        base = (3000 * np.sin(2 * np.pi * 5.0 * t))[:, None] + np.arange(9)[None, :] * 100
        per_node = []
        for node in range(self.nodes):
            ids, data = c.encode_strain(base.astype(np.int64) + node, first, node)
            sel = np.flatnonzero(j % 10 == 0)
            aids, adata = c.encode_angle(
                j[sel], np.zeros(sel.size), np.zeros(sel.size), np.zeros(sel.size), node
            )
            key = np.concatenate([np.repeat(j, 3) * 4.0 + np.tile(np.arange(3), n), j[sel] * 4.0 + 3])
            order = np.argsort(key, kind="stable")
            per_node.append((np.concatenate([ids, aids])[order], np.concatenate([data, adata])[order]))
        ids = np.stack([p[0] for p in per_node], axis=1).reshape(-1)  # interleave nodes
        data = np.stack([p[1] for p in per_node], axis=1).reshape(-1, 8)
        return [
            can.Message(arbitration_id=i, data=d, is_extended_id=False)
            for i, d in zip(ids.tolist(), [bytes(x) for x in data], strict=True)
        ]

    def run(self) -> None:
        chunk_samples = max(1, int(round(self.sample_rate * 0.05)))
        total = int(self.sample_rate * self.seconds)
        t0 = time.perf_counter()
        send = self.bus.send
        first = 0
        while first < total:
            n = min(chunk_samples, total - first)
            msgs = self._chunk(first, n)
            for m in msgs:
                due = t0 + self.sent / self.rate
                ahead = due - time.perf_counter()
                if ahead > 0.001:
                    time.sleep(ahead)
                elif ahead < 0:
                    self.late_max = max(self.late_max, -ahead)
                send(m)
                self.sent += 1
            first += n
            self.samples = first
        self.elapsed = time.perf_counter() - t0
        self.cpu = time.thread_time()


def logger_loop(bus: can.BusABC, path: str, stop: threading.Event, count: list[int]) -> None:
    """python-can's ``can.logger`` main loop (can/logger.py), stoppable."""
    logger = can.Logger(filename=path)
    try:
        while not stop.is_set():
            msg = bus.recv(1)
            if msg is not None:
                logger(msg)
                count[0] += 1
    finally:
        logger.stop()


def recv_loop(bus: can.BusABC, stop: threading.Event, count: list[int]) -> None:
    """can.logger's loop without its writer: python-can's ``bus.recv(1)`` per frame, nothing else."""
    while not stop.is_set():
        if bus.recv(1) is not None:
            count[0] += 1


def phase(nodes: int, rate: float, seconds: float, with_logger: bool, tmp: str, tag: str,
          batch_interval_s: float | None = None, with_recv: bool = False) -> dict:  # fmt: skip
    ch = f"bench-ingest-{tag}"
    cfg = make_config(nodes, queue_size=2_000_000, batch_interval_s=batch_interval_s)
    rx = can.Bus(interface="virtual", channel=ch)
    samples = {w.name: 0 for w in cfg.wheels}

    def on_block(b):
        samples[b.wheel] += b.time_s.shape[0]

    reader = Reader(rx, cfg, on_block=on_block, recv_timeout=0.05)
    stop = threading.Event()
    lcount = [0]
    lthread = None
    if with_logger:
        lbus = can.Bus(interface="virtual", channel=ch)
        lthread = threading.Thread(target=logger_loop, args=(lbus, f"{tmp}/can_logger.log", stop, lcount),
                                   name="can.logger", daemon=True)  # fmt: skip
        lthread.start()
    rcount = [0]
    rthread = None
    if with_recv:
        rbus = can.Bus(interface="virtual", channel=ch)
        rthread = threading.Thread(target=recv_loop, args=(rbus, stop, rcount), name="recv-only", daemon=True)
        rthread.start()
    reader.start()
    sender = Sender(ch, nodes, rate, seconds)
    cpu0 = time.process_time()
    sender.start()
    sender.join()
    # wait (bounded) for the receivers to catch up, then stop and drain
    deadline = time.perf_counter() + 30
    while time.perf_counter() < deadline and (
        reader.frames.qsize() > 0 or (with_logger and lcount[0] < sender.sent)
    ):
        time.sleep(0.05)
    rx_cpu = thread_cpu(reader._rx)
    wk_cpu = thread_cpu(reader._worker)
    switches = {name: thread_switches(t) for name, t in
                (("rx", reader._rx), ("worker", reader._worker), ("can.logger", lthread))}  # fmt: skip
    lg_cpu = thread_cpu(lthread) if lthread is not None else 0.0
    rc_cpu = thread_cpu(rthread) if rthread is not None else 0.0
    reader.stop()
    reader.check()
    stop.set()
    if lthread is not None:
        lthread.join(5)
        lbus.shutdown()
    if rthread is not None:
        rthread.join(5)
        rbus.shutdown()
    cpu = time.process_time() - cpu0
    c = reader.counters()
    rx.shutdown()
    sender.bus.shutdown()
    expected = sender.samples
    lost = sum(expected - v for v in samples.values())
    return dict(sent=sender.sent, elapsed=sender.elapsed, late_max=sender.late_max, counters=c,
                lost=lost, samples=samples, expected=expected, rx_cpu=rx_cpu, wk_cpu=wk_cpu, lg_cpu=lg_cpu,
                lcount=lcount[0], proc_cpu=cpu, snd_cpu=sender.cpu, rc_cpu=rc_cpu,
                rcount=rcount[0], switches=switches,
                batch_interval_s=cfg.daq.batch_interval_s)  # fmt: skip


def count_work(make_proc, batches: list) -> tuple[float, float, float, list]:
    """Python lines, Python calls and C calls per batch of the worker's path over ``batches``
    (after the first 10, which start the streams; a fresh ``make_proc()`` for each count), and the
    most frequent C calls per batch."""
    from collections import Counter

    from itire.daq.reader import chunk_columns

    lines, py, cc = Counter(), Counter(), Counter()

    def tracer(frame, event, arg):
        if event == "line":
            lines[frame.f_code.co_name] += 1
        return tracer

    def profiler(frame, event, arg):
        if event == "c_call":
            cc[getattr(arg, "__qualname__", None) or getattr(arg, "__name__", "?")] += 1
        elif event == "call":
            py[frame.f_code.co_name] += 1

    rest = batches[10:]
    for hook, on in ((sys.settrace, tracer), (sys.setprofile, profiler)):
        proc = make_proc()
        for ch in batches[:10]:
            proc.process_columns(*chunk_columns(ch))
        hook(on)
        try:
            for ch in rest:
                proc.process_columns(*chunk_columns(ch))
        finally:
            hook(None)
    n = len(rest)
    top = [(k, v / n) for k, v in cc.most_common(8)]
    return sum(lines.values()) / n, sum(py.values()) / n, sum(cc.values()) / n, top


#: the worker's stages timed by ``--stages``: (label, owner, attribute); nested stages are inside
#: ``process_arrays`` (decode and assembly: the rest of it is the per-wheel glue)
STAGES = (
    ("columns", "itire.daq.reader", "message_columns"),
    ("group", "itire.daq.codec:Contract", "group_classical"),
    ("rows", "itire.daq.assembler:FrameProcessor", "_rows_grouped"),
    ("batch", "itire.daq.assembler:FrameProcessor", "_batch"),
    ("commit", "itire.daq.assembler:WheelAssembler", "_commit_batch"),
    ("block", "itire.daq.assembler:WheelAssembler", "_block"),
    ("process_arrays", "itire.daq.assembler:FrameProcessor", "process_arrays"),
)


class StageTimer:
    """Thread CPU (``time.thread_time_ns``) spent in each of :data:`STAGES`, summed, while active
    (wrappers set on the owners and removed on exit; each costs a clock read or two)."""

    def __init__(self) -> None:
        import collections

        self.ns: collections.Counter = collections.Counter()
        self._saved: list = []

    def __enter__(self) -> StageTimer:
        import functools
        import importlib

        for label, owner, name in STAGES:
            mod, _, cls = owner.partition(":")
            obj = importlib.import_module(mod)
            obj = getattr(obj, cls) if cls else obj
            f = getattr(obj, name)

            def timed(*a, _f=f, _label=label, **k):
                t0 = time.thread_time_ns()
                try:
                    return _f(*a, **k)
                finally:
                    self.ns[_label] += time.thread_time_ns() - t0

            self._saved.append((obj, name, f))
            setattr(obj, name, functools.wraps(f)(timed))
        return self

    def __exit__(self, *exc) -> None:
        for obj, name, f in reversed(self._saved):
            setattr(obj, name, f)
        self._saved.clear()


def worker_only(nodes: int, fs: float, seconds: float, batch_s: float, repeat: int = 5,
                count: bool = False, pause_s: float = 0.0, stages: bool = False) -> None:  # fmt: skip
    """The worker's path alone (``chunk_columns`` + ``FrameProcessor.process_columns``, no threads)
    over ``seconds`` of ``nodes`` nodes at ``fs`` cut into ``batch_s`` batches, classical frames
    (3 strain frames per sample, an angle frame every 10) against CAN FD frames (one per three
    instants); CPU per batch, per frame and per second of driving (best of ``repeat``)."""
    from itire.daq import reader as daq_reader
    from itire.daq.assembler import FrameProcessor

    c = default_contract()
    cfg = make_config(nodes, 2_000_000, batch_s)
    n = int(fs * seconds)
    j = np.arange(n)
    t = j / fs
    pause = f", a {1e3 * pause_s:g} ms sleep before each batch" if pause_s else ", back to back"
    print(f"worker only: {nodes} nodes at {fs:g} Hz, {seconds:g} s, {1e3 * batch_s:g} ms batches{pause}, "
          f"best of {repeat}")  # fmt: skip
    for fd in (False, True):
        out = []
        for node in range(nodes):
            counts = ((3000 * np.sin(2 * np.pi * 5 * t))[:, None] + np.arange(9) * 100 + node).astype(
                np.int64
            )
            ang, idx = (0.05 * j) % (2 * np.pi) - np.pi, (0.05 * j) // (2 * np.pi)
            if fd:
                ids, data = c.encode_fd(counts, 0, node, angle_rad=ang, index_count=idx)
                tt = t[::3][: ids.shape[0]] + 2 / fs  # an FD frame leaves with its last instant
            else:
                ids, data = c.encode_strain(counts, 0, node)
                sel = j[j % 10 == 0]
                aids, adata = c.encode_angle(sel, ang[sel], idx[sel], np.full(sel.size, 50.0), node)
                ids, data = np.concatenate([ids, aids]), np.concatenate([data, adata])
                tt = np.concatenate([np.repeat(t, 3), t[sel] + 1e-5])
            out += list(zip(tt.tolist(), ids.tolist(), [bytes(d) for d in data], strict=True))
        out.sort(key=lambda f: f[0])
        msgs = [can.Message(timestamp=1000.0 + a, arbitration_id=i, data=d, is_extended_id=False,
                            is_fd=len(d) > 8) for a, i, d in out]  # fmt: skip
        edges = np.searchsorted(
            [m.timestamp for m in msgs], 1000.0 + np.arange(batch_s, seconds + batch_s, batch_s)
        )
        batches = [
            [msgs[a:b]] for a, b in zip([0, *edges[:-1].tolist()], edges.tolist(), strict=True) if b > a
        ]
        best = float("inf")
        best_stages = {}
        for _ in range(repeat):
            proc = FrameProcessor(cfg.wheels, cfg.contract(), cfg.daq.reorder_window)
            timer = StageTimer()
            if stages:
                timer.__enter__()
            try:
                if pause_s:  # the worker's CPU per batch when it sleeps between batches, as it does live
                    cpu = 0.0
                    for ch in batches:
                        time.sleep(pause_s)
                        t0 = time.thread_time()
                        proc.process_columns(*daq_reader.chunk_columns(ch))
                        cpu += time.thread_time() - t0
                else:
                    t0 = time.thread_time()
                    for ch in batches:
                        proc.process_columns(*daq_reader.chunk_columns(ch))
                    cpu = time.thread_time() - t0
            finally:
                timer.__exit__()
            if cpu < best:
                best, best_stages = cpu, dict(timer.ns)
        per = len(msgs) / len(batches)
        kind = "CAN FD   " if fd else "classical"
        if count:
            n_lines, n_py, n_c, top = count_work(
                lambda: FrameProcessor(cfg.wheels, cfg.contract(), cfg.daq.reorder_window), batches
            )
            most = ", ".join(f"{k} {v:.0f}" for k, v in top)
            print(f"  {kind}: per batch {n_lines:.0f} Python lines, {n_py:.0f} Python calls, {n_c:.0f} C "
                  f"calls (most: {most})")  # fmt: skip
        print(f"  {kind}: {len(msgs) / seconds:7,.0f} frames/s, {per:4.0f} frames/batch: "
              f"worker {1e6 * best / len(batches):4.0f} us/batch, {1e6 * best / len(msgs):5.2f} us/frame, "
              f"{100 * best / seconds:.2f} % of a core per second of driving")  # fmt: skip
        if stages:
            nb = len(batches)
            parts = ", ".join(f"{k} {v / 1e3 / nb:.0f}" for k, v in best_stages.items())
            print(f"    stages, us/batch (thread CPU, best run's; batch, commit and block are inside "
                  f"process_arrays): {parts}")  # fmt: skip


def calibrate(pause_s: float = 0.02, reps: int = 40) -> None:
    """What a thread pays for code it touches right after a sleep, against back to back (thread CPU,
    median of ``reps``): 16 different numpy calls on 4-element arrays, the same work in plain
    Python on lists, one numpy call 15 times; and whether the batch's kind of numpy calls lets a
    thread waiting for the GIL in (a second thread spinning in Python, the switch interval 1 s: it
    runs only when the GIL is released)."""
    a, b, f = np.arange(4), np.arange(4) + 3, np.arange(4.0)
    lst, lst2, flt = [0, 1, 2, 3], [3, 4, 5, 6], [0.0, 1.0, 2.0, 3.0]

    def numpy_calls():
        e = (a == 0) | (a > 100)
        a.cumsum() - a, np.arange(4).repeat(a), np.logical_or.reduce(e), np.maximum(a, b), a * 3 + b
        f.tolist(), np.minimum(a, 2), b // 3, np.array([1, 2, 3, 4]), a[b > 4], f + 1.0, np.where(e, a, b)
        a.nonzero()

    def python_lists():
        c, acc = [0], 0
        for x in lst[:-1]:
            acc += x
            c.append(acc)
        e = [x == 0 or x > 100 for x in lst]
        (
            [i for i, x in enumerate(lst) for _ in range(x)],
            any(e),
            [max(x, y) for x, y in zip(lst, lst2, strict=True)],
        )
        (
            [x * 3 + y for x, y in zip(lst, lst2, strict=True)],
            [min(x, 2) for x in lst],
            [y // 3 for y in lst2],
            [1, 2, 3, 4],
        )
        (
            [x for x, y in zip(lst, lst2, strict=True) if y > 4],
            [x + 1.0 for x in flt],
            [x if q else y for x, y, q in zip(lst, lst2, e, strict=True)],
        )
        [i for i, x in enumerate(lst) if x]

    def one_call_15_times():
        for _ in range(15):
            a + b

    print(f"calibration: thread CPU of a piece of code back to back and right after a {1e3 * pause_s:g} ms "
          f"sleep (median of {reps})")  # fmt: skip
    for fn in (numpy_calls, python_lists, one_call_15_times):
        got = []
        for pause in (0.0, pause_s):
            runs = []
            for _ in range(reps):
                if pause:
                    time.sleep(pause)
                sum(range(3))  # the interpreter awake first
                t0 = time.thread_time_ns()
                fn()
                runs.append(time.thread_time_ns() - t0)
            got.append(float(np.median(runs)) / 1e3)
        print(f"  {fn.__name__:18s}: back to back {got[0]:6.1f} us, after the sleep {got[1]:6.1f} us")
    rng = np.random.default_rng(0)
    code = rng.integers(0, 66, 310).astype(np.uint8)
    order = code.argsort(kind="stable")
    words, table = np.arange(310, dtype=np.uint64), np.arange(65536.0)
    counts = rng.integers(-3000, 3000, (34, 9)).astype(np.int16)
    big, pts, cu = np.arange(2700.0), np.arange(12) * 10, np.arange(100)
    calls = {
        "argsort(kind='stable') of 310 uint8": lambda: code.argsort(kind="stable"),
        "take of 310": lambda: table.take(order),
        "gather of 310 words": lambda: words[order],
        "the conversion's gather (34 x 9)": lambda: table[counts.view(np.uint16)],
        "a ufunc on 2700 float64": lambda: big + 1.0,
        "searchsorted of 100 in 12": lambda: pts.searchsorted(cu, side="right"),
        "bincount of 310": lambda: np.bincount(code, minlength=66),
        "time.sleep(0) (releases the GIL)": lambda: time.sleep(0),
        "np.sort of 100,000 float64": lambda: np.sort(big.repeat(37)[::-1]),
    }
    old = sys.getswitchinterval()
    sys.setswitchinterval(1.0)
    spins, done = [0], threading.Event()

    def spin():
        while not done.is_set():
            spins[0] += 1

    t = threading.Thread(target=spin, daemon=True)
    t.start()
    time.sleep(0.01)
    print("  a thread waiting for the GIL got it during (of 200 calls each):")
    try:
        for name, call in calls.items():
            n = 0
            for _ in range(200):
                before = spins[0]
                call()
                n += spins[0] != before
            print(f"    {name:36s}: {n / 2:3.0f} %")
    finally:
        done.set()
        t.join()
        sys.setswitchinterval(old)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0, help="phase 1 duration (default 60)")
    ap.add_argument("--rate", type=float, default=27000.0, help="phase 1 frames/s (default 27000)")
    ap.add_argument("--nodes", type=int, default=9, help="simulated nodes (default 9: 3x a 1 Mbit/s bus)")
    ap.add_argument("--side-seconds", type=float, default=10.0, help="phase 2 duration (default 10)")
    ap.add_argument("--side-rate", type=float, default=27000.0, help="phase 2 frames/s (default 27000)")
    ap.add_argument("--batch-interval", type=float, action="append",
                    help="daq.batch_interval_s of the side-by-side phase, s (repeatable; default: the "
                         "example configuration's, 0.025)")  # fmt: skip
    ap.add_argument("--switch-interval", type=float, default=None,
                    help="sys.setswitchinterval for the whole process, s (both receivers alike; "
                         "default: the interpreter's, 0.005): how often a thread holding the GIL is "
                         "asked to yield")  # fmt: skip
    ap.add_argument("--worker-only", action="store_true",
                    help="only the worker's path, no threads: classical vs CAN FD frames of --nodes "
                         "nodes at 1 kHz, CPU per batch and per second of driving (--side-seconds "
                         "of driving)")  # fmt: skip
    ap.add_argument("--with-recv", action="store_true",
                    help="side by side also python-can's recv(1) loop alone (can.logger without its "
                         "writer: what python-can's recv costs per frame; one more receiver for the "
                         "sender to copy every frame to)")  # fmt: skip
    ap.add_argument("--pause", type=float, action="append",
                    help="with --worker-only: sleep this long (s) before each batch and take the worker's "
                         "thread CPU per batch, as live, where it sleeps until the next batch is due "
                         "(repeatable; default: back to back)")  # fmt: skip
    ap.add_argument("--count", action="store_true",
                    help="with --worker-only: count the worker's Python lines, Python calls and C calls "
                         "per batch (sys.settrace / sys.setprofile; numpy's operators on arrays are "
                         "not calls and are not counted)")  # fmt: skip
    ap.add_argument("--stages", action="store_true",
                    help="with --worker-only: the thread CPU per batch of each stage of the worker's path "
                         "(the Messages' columns, the grouping, the rows, the batch across wheels, each "
                         "wheel's commit and block)")  # fmt: skip
    ap.add_argument("--calibrate", action="store_true",
                    help="only what code costs right after a sleep (numpy calls, plain Python) and "
                         "whether the batch's kind of numpy calls hands the GIL to a waiting "
                         "thread")  # fmt: skip
    args = ap.parse_args()
    if args.calibrate:
        calibrate()
        return
    if args.switch_interval is not None:
        sys.setswitchinterval(args.switch_interval)
    if args.worker_only:
        for bi in args.batch_interval or [0.025]:
            for pause in args.pause or [0.0]:
                worker_only(args.nodes, 1000.0, args.side_seconds, bi, count=args.count, pause_s=pause,
                            stages=args.stages)  # fmt: skip
        return
    faults = ("gaps", "missing", "dropped", "duplicates", "late", "malformed", "unknown")
    us = 1e6
    with tempfile.TemporaryDirectory() as tmp:
        r = phase(args.nodes, args.rate, args.seconds, False, tmp, "p1")
        c = r["counters"]
        n = c["frames_received"]
        bad = {k: v for k, v in c.items() if v and any(f in k for f in faults)}
        rate = r["sent"] / r["elapsed"]
        ok = r["lost"] == 0 and not bad and n == r["sent"]
        print(
            f"phase 1: itire reader alone, {args.nodes} nodes, {r['sent']:,} frames in {r['elapsed']:.1f} s"
        )
        print(f"  sustained {rate:,.0f} frames/s (sender's worst lateness {1e3 * r['late_max']:.1f} ms)")
        print(f"  frames received {n:,} of {r['sent']:,}; samples out {sum(r['samples'].values()):,} "
              f"of {r['expected'] * args.nodes:,}; lost samples {r['lost']}")  # fmt: skip
        print(
            f"  queue_dropped {c['queue_dropped']}; faults {bad or 'none'}; "
            f"ZERO LOSS: {'yes' if ok else 'NO'}"
        )
        rx_us, wk_us = us * r["rx_cpu"] / n, us * r["wk_cpu"] / n
        print(f"  CPU/frame: itire rx {rx_us:.1f} us + worker {wk_us:.1f} us = {rx_us + wk_us:.1f} us; "
              f"process {us * r['proc_cpu'] / n:.1f} us, sender {us * r['snd_cpu'] / n:.1f} us")  # fmt: skip
        for bi in args.batch_interval or [None]:
            side(args, tmp, bi)


def side(args, tmp: str, batch_interval_s: float | None) -> None:
    us = 1e6
    r = phase(args.nodes, args.side_rate, args.side_seconds, True, tmp, f"p2-{batch_interval_s}",
              batch_interval_s, args.with_recv)  # fmt: skip
    c = r["counters"]
    n = c["frames_received"]
    rx_us, wk_us = us * r["rx_cpu"] / n, us * r["wk_cpu"] / n
    lg_us = us * r["lg_cpu"] / max(1, r["lcount"])
    bi = make_config(1, 1, batch_interval_s).daq.batch_interval_s
    print(f"phase 2: side by side, one virtual channel, {r['sent']:,} frames at "
          f"{r['sent'] / r['elapsed']:,.0f} frames/s, daq.batch_interval_s {bi:g}")  # fmt: skip
    print(f"  itire reader (recv+enqueue, decode, assemble, convert): {rx_us + wk_us:.1f} us/frame "
          f"(rx {rx_us:.1f} + worker {wk_us:.1f}), {n:,} frames, lost samples {r['lost']}")  # fmt: skip
    print(f"  python-can can.logger loop (recv -> candump .log):      {lg_us:.1f} us/frame, "
          f"{r['lcount']:,} frames")  # fmt: skip
    if r["rcount"]:
        rc_us = us * r["rc_cpu"] / r["rcount"]
        print(f"  python-can recv(1) loop alone (can.logger without writing):  {rc_us:.1f} us/frame, "
              f"{r['rcount']:,} frames: can.logger's writer {lg_us - rc_us:.1f} us/frame, itire's "
              f"worker {wk_us:.1f}")  # fmt: skip
    turns = r["elapsed"] / r["batch_interval_s"]
    sw = ", ".join(f"{k} {v[0] / turns:.2f} / {v[1] / turns:.2f}" for k, v in r["switches"].items())
    print(f"  context switches per batch interval, voluntary / involuntary (/proc): {sw}")
    print(f"  itire reader / can.logger = {(rx_us + wk_us) / lg_us:.2f}x (goal <= 1.0x; {args.nodes} nodes, "
          f"GIL switch interval {sys.getswitchinterval() * 1e3:g} ms)")  # fmt: skip


if __name__ == "__main__":
    main()
