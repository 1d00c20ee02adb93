"""The live pair's warm start (r1/r2 fits from the pair mean's fit) against cold fits, on physics
unlike the estimator's tire file: the true inflation pressure 10 % above the file's, the
self-consistent patch law, a patch law exponent of 0.7 (the file's 0.5).

    python bench/bench_pair_warm_mismatch.py

45 s of the bench drive of ``bench_e2e.py`` (wheel 1, 10-30 km/h, 400-900 N, slip 0/+0.02/-0.03)
with slip angles 0, 2, -3 deg by segment, through the live :class:`EstimationStage` in 25 ms blocks;
per rosette of the pair: revolutions, finite estimates, ``poor_fit``, Fz and Fx rms error against
the applied loads (N). Cold: ``FrtmFitter.warm_from`` switched off (each rosette from its own last
revolution, as before the warm start)."""

import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from bench_e2e import drive  # noqa: E402

from itire.config import config_from_dict  # noqa: E402
from itire.estimator.frtm_fit import FrtmFitter  # noqa: E402
from itire.records import FLAG_POOR_FIT, SampleBlock  # noqa: E402
from itire.service.estimation import EstimationStage  # noqa: E402
from itire.simulator.generate import simulate, truth_for_time  # noqa: E402
from itire.simulator.scenario import scenario_from_dict  # noqa: E402
from itire.tire import TireParams  # noqa: E402


def run(case: str, cold: bool) -> dict:
    d = drive(0.75, 0, 1000.0, (10.0, 30.0))
    if case == "p0+10%":
        d["tire"] = {"p0": TireParams().p0 * 1.10}
    elif case == "self-consistent":
        d["contact"] = {"patch_law": "self-consistent"}
    elif case == "exponent 0.7":
        d["contact"] = {"exponent": 0.7}
    # lateral load: slip angles on the segments so the pair's lateral part is non-trivial
    for i, s in enumerate(d["segments"]):
        s["slip_angle_deg"] = [0.0, 2.0, -3.0][i % 3]
    res = simulate(scenario_from_dict(d, case), seed=1)
    rec = res.record
    bus = {"interface": "virtual", "channel": "bench-pair-warm"}
    cfg = config_from_dict(
        {"bus": bus, "wheels": [{"name": "w1", "node": 0}]}, source="bench_pair_warm_mismatch"
    )
    orig = FrtmFitter.warm_from
    if cold:
        FrtmFitter.warm_from = lambda self, ch, r: None
    try:
        st = EstimationStage(cfg)
        out = []
        sat = np.zeros((25, rec.strain_ue.shape[1]), bool)
        for a in range(0, len(rec.time_s), 25):
            b = min(len(rec.time_s), a + 25)
            blk = SampleBlock("w1", tuple(rec.channels), a, rec.time_s[a:b].copy(), rec.strain_ue[a:b].copy(),
                              sat[: b - a].copy(), rec.angle_rad[a:b].copy())  # fmt: skip
            st.process_block(blk)
            out += st.take_fresh()
        st.flush()
        out += st.take_fresh()
    finally:
        FrtmFitter.warm_from = orig
    rows = {}
    for ch in ("r1.circ", "r2.circ"):
        es = [e for e in out if e.channel == ch]
        ez: list[float] = []
        ex: list[float] = []
        fin = poor = 0
        for e in es:
            t = truth_for_time(res.truth, 0.5 * (e.t_start_s + e.t_end_s))
            if t is None:
                continue
            if math.isfinite(e.fz_n):
                fin += 1
                ez.append(e.fz_n - t.fz_n)
                ex.append(e.fx_n - t.fx_n)
            poor += bool(e.flags & FLAG_POOR_FIT)
        rows[ch] = (
            len(es),
            fin,
            poor,
            float(np.sqrt(np.mean(np.square(ez)))),
            float(np.sqrt(np.mean(np.square(ex)))),
        )
    return rows


def main() -> None:
    print(__doc__.split("\n\n")[0])
    for case in ("p0+10%", "self-consistent", "exponent 0.7"):
        for cold in (False, True):
            r = run(case, cold)
            parts = [f"{ch} n {v[0]} finite {v[1]} poor_fit {v[2]} Fz rms {v[3]:.2f} N Fx rms {v[4]:.2f} N"
                     for ch, v in r.items()]  # fmt: skip
            print(f"{case:16s} {'cold' if cold else 'warm'}: " + "; ".join(parts), flush=True)


if __name__ == "__main__":
    main()
