"""CPU per frame on the real kernel path: itire's reader beside candump and python-can's logger.

Runs inside user-mode Linux, where ``vcan0`` is a real SocketCAN interface (the in-process
virtual bus of ``bench_daq_ingest.py`` hides the syscall per frame that dominates on the car)::

    bash tests/vcan/run.sh --cmd '.venv/bin/python bench/bench_vcan_ingest.py'
    bash tests/vcan/run.sh --cmd '.venv/bin/python bench/bench_vcan_ingest.py --wheels 1 --seconds 30'

What it does, in one run on one stream:

1. writes the stream of ``--wheels`` simulated sensor nodes at ``--rate-hz`` (3 strain frames per
   sample, an angle frame every 10 samples, the DBC's frames) as a candump log with timestamps;
2. starts four receivers on ``vcan0``, each its own process: the itire reader (receive thread +
   batch worker: decode, assemble, convert, every fault check, exactly as ``itire run`` runs it,
   without estimation) with bulk receive (``recvmmsg``, the default) and once more with
   ``daq.bulk_receive: false`` (python-can's ``bus.recv`` per frame), ``candump -L vcan0 > file``
   (can-utils, C) and ``python -m can.logger -i socketcan -c vcan0 -f file.log`` (python-can's
   own logger);
3. once all three are listening, replays the log with ``canplayer`` (real time) and takes each
   receiver's CPU time (utime + stime from ``/proc/PID/stat``) before and after.

It prints frames received and CPU per frame for each, and the ratios to candump and can.logger.
UML is one slow CPU: the absolute figures are UML's, the ratios are what carries over to the car.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "itire.yaml"
TICK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """utime + stime of a process (all its threads), seconds."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def make_config_dict(wheels: int, rate_hz: float, channel: str, bulk: bool = True) -> dict:
    d = yaml.safe_load(EXAMPLE.read_text())
    base = d["wheels"][0]
    base["tire"] = str(EXAMPLE.parent / base["tire"])
    d["wheels"] = [{**base, "name": f"w{n + 1}", "node": n, "sample_rate_hz": rate_hz} for n in range(wheels)]
    d["bus"] = {"interface": "socketcan", "channel": channel}
    d["daq"]["bulk_receive"] = bulk
    return d


def write_stream(path: Path, wheels: int, rate_hz: float, seconds: float, channel: str) -> int:
    """A candump log of ``wheels`` nodes' frames, in time order; returns the frame count."""
    from itire.daq.codec import default_contract

    c = default_contract()
    n = int(rate_hz * seconds)
    j = np.arange(n)
    t = j / rate_hz
    base = (3000 * np.sin(2 * np.pi * 5.0 * t))[:, None] + np.arange(9)[None, :] * 100
    rows = []
    for node in range(wheels):
        ids, data = c.encode_strain(base.astype(np.int64) + node, 0, node)
        sel = np.flatnonzero(j % 10 == 0)
        aids, adata = c.encode_angle(j[sel], np.zeros(sel.size), np.zeros(sel.size), np.zeros(sel.size), node)
        ts = (
            np.concatenate([np.repeat(t, 3), t[sel]])
            + node * 1e-5
            + 1e-6 * np.concatenate([np.tile(np.arange(3), n), np.full(sel.size, 3)])
        )
        rows.append((ts, np.concatenate([ids, aids]), np.concatenate([data, adata])))
    ts = np.concatenate([r[0] for r in rows])
    ids = np.concatenate([r[1] for r in rows])
    data = np.concatenate([r[2] for r in rows])
    order = np.argsort(ts, kind="stable")
    with path.open("w") as f:
        for k in order.tolist():
            f.write(f"({1000.0 + ts[k]:.6f}) {channel} {ids[k]:03X}#{bytes(data[k]).hex().upper()}\n")
    return int(order.size)


def itire_receiver(config_path: str) -> None:
    """The child: itire's reader on the configured socketcan bus until SIGTERM; prints counters."""
    import can

    from itire.config import load_config
    from itire.daq.reader import Reader

    cfg = load_config(config_path)
    bus = can.Bus(**cfg.bus.bus_kwargs())  # as itire run opens it
    samples = [0]

    def on_block(b):
        samples[0] += b.time_s.shape[0]

    reader = Reader(bus, cfg, on_block=on_block, recv_timeout=0.05)
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    reader.start()
    print(f"ready (daq.bulk_receive: {cfg.daq.bulk_receive})", flush=True)
    while not stopping:
        signal.pause()
    reader.stop()
    reader.check()
    c = reader.counters()
    calls = reader.bulk_receiver.calls if reader.bulk_receiver is not None else 0
    bus.shutdown()
    counted = {k: v for k, v in c.items() if v and k != "frames_received"}
    print(f"frames {c['frames_received']} samples {samples[0]} recvmmsg calls {calls} counters {counted}",
          flush=True)  # fmt: skip


def wait_line(proc: subprocess.Popen, want: str, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            raise SystemExit(f"bench_vcan_ingest: receiver exited before '{want}' (rc {proc.poll()})")
        if want in line:
            return line
    raise SystemExit(f"bench_vcan_ingest: no '{want}' within {timeout} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--wheels", type=int, default=1, help="sensor nodes in the stream (default 1)")
    ap.add_argument("--rate-hz", type=float, default=1000.0, help="sample rate per node (default 1000)")
    ap.add_argument("--seconds", type=float, default=20.0, help="stream duration (default 20)")
    ap.add_argument("--itire-child", metavar="CONFIG", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.itire_child:
        itire_receiver(args.itire_child)
        return
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        cfg_path = tmpd / "itire.yaml"
        cfg_path.write_text(yaml.safe_dump(make_config_dict(args.wheels, args.rate_hz, args.channel)))
        cfg_recv = tmpd / "itire-recv.yaml"
        cfg_recv.write_text(yaml.safe_dump(make_config_dict(args.wheels, args.rate_hz, args.channel, False)))
        stream = tmpd / "stream.log"
        n_frames = write_stream(stream, args.wheels, args.rate_hz, args.seconds, args.channel)
        py = sys.executable
        itire = subprocess.Popen([py, __file__, "--itire-child", str(cfg_path)], stdout=subprocess.PIPE,
                                 text=True, cwd=REPO)  # fmt: skip
        itire_recv = subprocess.Popen([py, __file__, "--itire-child", str(cfg_recv)], stdout=subprocess.PIPE,
                                      text=True, cwd=REPO)  # fmt: skip
        dump_file = (tmpd / "candump.log").open("w")
        candump = subprocess.Popen(["candump", "-L", args.channel], stdout=dump_file)
        logger_cmd = [py, "-u", "-m", "can.logger", "-i", "socketcan", "-c", args.channel,
                      "-f", str(tmpd / "can_logger.log")]  # fmt: skip
        canlog = subprocess.Popen(logger_cmd, stdout=subprocess.PIPE, text=True)
        try:
            wait_line(itire, "ready", 300)
            wait_line(itire_recv, "ready", 300)
            wait_line(canlog, "Connected", 300)
            time.sleep(0.5)  # candump has no ready line; it is C and listening long before python is
            procs = {"itire reader (bulk recvmmsg)": itire, "itire reader (python-can recv)": itire_recv,
                     "candump -L > file": candump, "python -m can.logger": canlog}  # fmt: skip
            before = {k: cpu_s(p.pid) for k, p in procs.items()}
            t0 = time.monotonic()
            subprocess.run(["canplayer", "-I", str(stream)], check=True)
            play_s = time.monotonic() - t0
            time.sleep(1.0)  # let the receivers drain their sockets (bounded, not a wait for a state)
            after = {k: cpu_s(p.pid) for k, p in procs.items()}
        finally:
            itire.send_signal(signal.SIGTERM)
            itire_recv.send_signal(signal.SIGTERM)
            candump.send_signal(signal.SIGINT)
            canlog.send_signal(signal.SIGINT)
            out, _ = itire.communicate(timeout=120)
            out_recv, _ = itire_recv.communicate(timeout=120)
            candump.wait(30)
            canlog.communicate(timeout=60)
            dump_file.close()

        def frames_of(text: str) -> int:
            return int(text.split("frames ", 1)[1].split()[0]) if "frames " in text else 0

        got = {
            "itire reader (bulk recvmmsg)": frames_of(out),
            "itire reader (python-can recv)": frames_of(out_recv),
            "candump -L > file": sum(1 for _ in (tmpd / "candump.log").open()),
            "python -m can.logger": sum(1 for _ in (tmpd / "can_logger.log").open()),
        }
    print(f"vcan ingest: {args.wheels} node(s) at {args.rate_hz:.0f} Hz, {n_frames:,} frames replayed by "
          f"canplayer in {play_s:.1f} s ({n_frames / play_s:,.0f} frames/s) on {args.channel}")  # fmt: skip
    for tag, text in (("bulk", out), ("recv", out_recv)):
        print(f"itire ({tag}): {text.strip().splitlines()[-1] if text.strip() else '(no output)'}")
    us = {k: 1e6 * (after[k] - before[k]) / max(1, got[k]) for k in got}
    print("| receiver | frames received | CPU s | CPU per frame | vs candump | vs can.logger |")
    print("|---|---|---|---|---|---|")
    ref_dump, ref_log = us["candump -L > file"], us["python -m can.logger"]
    for k in got:
        print(f"| {k} | {got[k]:,} of {n_frames:,} | {after[k] - before[k]:.2f} | {us[k]:.1f} µs | "
              f"{us[k] / ref_dump:.2f}× | {us[k] / ref_log:.2f}× |")  # fmt: skip


if __name__ == "__main__":
    main()
