"""Batch decode throughput of itire.daq.codec vs cantools' per-frame decode (prints frames/s).

python bench/bench_daq_decode.py [--frames 300000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from itire.daq.codec import default_contract, pack_payloads


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=300_000, help="frames per batch run (multiple of 3)")
    ap.add_argument("--batch", type=int, default=3000, help="frames per decode_batch call (reader-sized)")
    args = ap.parse_args()
    c = default_contract()
    rng = np.random.default_rng(0)
    n = args.frames // 3
    ids, data = c.encode_strain(rng.integers(-32768, 32768, (n, 9)), 0, 0)
    dlc = np.full(ids.shape[0], 8)
    payloads = [bytes(d) for d in data]

    def best(f, reps=5):
        t = []
        for _ in range(reps):
            t0 = time.perf_counter()
            f()
            t.append(time.perf_counter() - t0)
        return min(t)

    t_big = best(lambda: c.decode_batch(ids, data, dlc))
    b = args.batch

    def chunked():
        for i in range(0, ids.shape[0], b):
            c.decode_batch(ids[i : i + b], data[i : i + b], dlc[i : i + b])

    t_chunk = best(chunked)

    def from_bytes():  # what the reader does: bytes objects -> array -> decode
        for i in range(0, ids.shape[0], b):
            d, ln = pack_payloads(payloads[i : i + b])
            c.decode_batch(ids[i : i + b], d, ln)

    t_bytes = best(from_bytes)
    m = c.strain_msgs[0]
    k = 30_000
    t0 = time.perf_counter()
    for p in payloads[:k]:
        m.decode(p)
    t_ct = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(k):
        c.db.decode_message(int(ids[i]), payloads[i])
    t_ct2 = time.perf_counter() - t0
    nf = ids.shape[0]
    print(f"daq.codec decode_batch, one batch of {nf} frames: {nf / t_big / 1e6:.2f} M frames/s")
    print(f"daq.codec decode_batch, batches of {b}:          {nf / t_chunk / 1e6:.2f} M frames/s")
    print(f"  incl. bytes -> array packing, batches of {b}:  {nf / t_bytes / 1e6:.2f} M frames/s")
    print(f"cantools Message.decode per frame:            {k / t_ct / 1e3:.0f} k frames/s")
    print(f"cantools Database.decode_message per frame:   {k / t_ct2 / 1e3:.0f} k frames/s")


if __name__ == "__main__":
    main()
