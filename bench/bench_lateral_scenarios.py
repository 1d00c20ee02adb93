"""The built-in lateral scenarios through the simulator and the offline estimator: a table.

For each of ``skidpad``, ``slalom`` and ``braking-in-a-turn`` (``simulator/scenarios/``: the
combined-slip patch of ``itire.physics.lateral``, the lateral bending on every rosette's circ
grid at its offset, the measurement chain with 3 ue noise, offsets and the ADC), seeded: the
strain record is estimated by ``itire.estimator.pipeline.estimate_record`` (FRTM-fit with the
lateral pass, the correct tire file and layout) and the fused rows are compared with the truth
table, revolution by revolution:

* ``revs``: revolutions with a fused Fy (of the record's truth revolutions);
* ``|Fy|max``: the largest applied lateral force, N; ``Fy/Fz``: the largest applied ratio;
* ``Fy err``: rms and largest per-revolution error of the fused Fy, N; ``Mz err``: the rms of Mz,
  N m; ``Fz err``: the rms of Fz, N (the in-plane fit with the lateral bending removed);
* ``2sd``: the share of revolutions whose applied Fy lies within 2 reported sigma.

Run: ``.venv/bin/python bench/bench_lateral_scenarios.py [--seed N] [--live [--cold-pair-fits]]``.
The figures depend only on the seed (no timing). ``--live`` estimates the record as the logger
does instead (:class:`itire.service.estimation.EstimationStage` fed 25 ms blocks of the wheel's
nine channels, a left wheel ``FL``; the pair's rosettes' in-plane fits warm-started from the pair
mean's fit); ``--cold-pair-fits`` with it starts those fits from their last revolution instead
(the rule before ``FrtmFitter.warm_from``), for a side-by-side table.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from itire.estimator.pipeline import estimate_record
from itire.simulator.generate import simulate
from itire.simulator.scenario import load_scenario

SCENARIOS = ("skidpad", "slalom", "braking-in-a-turn")


def live_estimates(record) -> list:
    """The record through the live estimation stage, 25 ms blocks: every row it outputs."""
    from itire.config import config_from_dict
    from itire.records import SampleBlock
    from itire.service.estimation import EstimationStage, _dispatch

    cfg = config_from_dict(
        {"bus": {"interface": "virtual", "channel": "bench"}, "wheels": [{"name": "FL", "node": 0}]},
        source="bench_lateral_scenarios",
    )
    channels = tuple(cfg.wheels[0].channels)
    strain = np.column_stack([record.channel(ch) for ch in channels])
    stage = EstimationStage(cfg)
    step = max(1, round(0.025 * record.sample_rate_hz))
    out = []
    for a in range(0, len(record.time_s), step):
        b = min(len(record.time_s), a + step)
        blk = SampleBlock("FL", channels, a, record.time_s[a:b], strain[a:b],
                          np.zeros((b - a, len(channels)), bool), record.angle_rad[a:b])  # fmt: skip
        out += _dispatch(stage, "block", blk)
    out += _dispatch(stage, "flush", None)
    rows = []
    for kind, obj in out:
        if kind == "result":
            rows.extend(obj.derived())
    return [e for e in rows if e.channel == "fused"]


def row(name: str, seed: int, live: bool = False) -> dict[str, float]:
    sc = load_scenario(name)
    res = simulate(sc, seed=seed)
    truth = {t.revolution: t for t in res.truth}
    if live:
        est = live_estimates(res.record)
    else:
        est = estimate_record(res.record, sc.tire, layout=sc.layout, side=sc.side)
    fused = [e for e in est if e.channel == "fused" and math.isfinite(e.fy_n) and e.revolution in truth]
    dfy = np.array([e.fy_n - truth[e.revolution].fy_n for e in fused])
    dmz = np.array([e.mz_nm - truth[e.revolution].mz_nm for e in fused])
    dfz = np.array([e.fz_n - truth[e.revolution].fz_n for e in fused])
    inside = np.mean([abs(d) <= 2 * e.fy_sd_n for d, e in zip(dfy, fused, strict=True)])
    fy = np.array([t.fy_n for t in res.truth])
    fz = np.array([t.fz_n for t in res.truth])
    return {
        "revs": len(fused),
        "of": len(res.truth),
        "fy_max": float(np.max(np.abs(fy))),
        "ratio": float(np.max(np.abs(fy) / fz)),
        "fy_rms": float(np.sqrt(np.mean(dfy**2))),
        "fy_worst": float(np.max(np.abs(dfy))),
        "mz_rms": float(np.sqrt(np.mean(dmz**2))),
        "fz_rms": float(np.sqrt(np.mean(dfz**2))),
        "cover": float(inside),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--live", action="store_true", help="the live estimation stage, not the offline pipeline")
    p.add_argument("--cold-pair-fits", action="store_true", help="with --live: no warm start from the mean")
    args = p.parse_args()
    if args.cold_pair_fits:
        from itire.estimator.frtm_fit import FrtmFitter

        FrtmFitter.warm_from = lambda self, channel, res: None  # the rule before the warm start
    print("| scenario | revs | \\|Fy\\|max [N] | Fy/Fz | Fy err rms / max [N] | Mz err rms [N m] ", end="")
    print("| Fz err rms [N] | 2sd |")
    print("|---|---|---|---|---|---|---|---|")
    for name in SCENARIOS:
        r = row(name, args.seed, args.live)
        print(
            f"| {name} | {r['revs']}/{r['of']} | {r['fy_max']:.0f} | {r['ratio']:.2f} | "
            f"{r['fy_rms']:.2f} / {r['fy_worst']:.2f} | {r['mz_rms']:.3f} | {r['fz_rms']:.2f} | "
            f"{100 * r['cover']:.0f} % |"
        )


if __name__ == "__main__":
    main()
