"""The estimation stage hands a revolution's group on with the DAQ block that holds its last
sample (``estimator.close_early``, the default), not with the block after it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from itire.config import config_from_dict
from itire.estimator.segmentation import close_margin
from itire.records import SampleBlock
from itire.service.estimation import EstimationStage, RevolutionResult, _dispatch, parse_estimator_settings
from itire.simulator.generate import simulate
from itire.simulator.scenario import scenario_from_dict

SCENARIO = {
    "name": "close-early",
    "sample_rate_hz": 1000.0,
    "measurement": {"ideal": False, "noise_ue_rms": 2.0, "offset_ue": 30.0},
    "segments": [{"revolutions": 8, "fz_n": 600.0, "speed_kmh": 15.0, "slip_ratio": 0.02}],
}


@pytest.mark.parametrize("close_early", [True, False])
def test_a_revolution_goes_out_with_the_block_that_ends_it(close_early):
    """Blocks of 25 samples, cut besides at the last sample of every r1/r2 window (r1's angle in
    [2 pi k - pi, 2 pi k + pi)), so every group's last sample ends a block: with the early close
    each group whose next sample lies past the window's end by more than the margin comes out of
    that block; the others, and every group without the early close, out of the next one."""
    cfg = config_from_dict(
        {"bus": {"interface": "virtual", "channel": "x"}, "wheels": [{"name": "w1", "node": 0}]},
        source="stage.yaml",
    )
    rec = simulate(scenario_from_dict(SCENARIO, "close-early"), seed=3).record
    n = len(rec.time_s)
    theta = np.unwrap(rec.angle_rad)
    ends = [int(np.searchsorted(theta, 2 * math.pi * k + math.pi)) for k in range(9)]
    cuts = sorted({*range(0, n, 25), *(e for e in ends if 0 < e < n), n})
    stage = EstimationStage(cfg, parse_estimator_settings({"close_early": close_early}))
    out_at: dict[int, tuple[int, int]] = {}  # revolution -> (its last sample, the block's last)
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        blk = SampleBlock("w1", rec.channels, a, rec.time_s[a:b], rec.strain_ue[a:b],
                          np.zeros((b - a, len(rec.channels)), bool), rec.angle_rad[a:b])  # fmt: skip
        for kind, obj in _dispatch(stage, "block", blk):
            if kind == "result":
                assert isinstance(obj, RevolutionResult) and obj.fused is not None
                if len(obj.sensors) == 3:  # (not the first: r3's first window began before the record)
                    out_at[obj.revolution] = (int(np.searchsorted(rec.time_s, obj.fused.t_end_s)), b - 1)
    # groups leave in revolution order: the first complete one waits for the incomplete one before
    out_at = {k: v for k, v in out_at.items() if k - 1 in out_at}
    assert len(out_at) >= 5
    assert all(last + 1 in cuts for last, _ in out_at.values())  # each group's last sample ends a block
    # the window closes on its last sample j when 2 theta_j - theta_{j-1} passes its end by more
    # than the margin (one window of this drive passes it by only 1.6e-4 rad: it waits)
    margin = close_margin(1e-3, 3 * 9.81 / 0.23)
    early = {
        k: 2 * theta[j] - theta[j - 1] - (2 * math.pi * k + math.pi) > margin for k, (j, _) in out_at.items()
    }
    assert sum(early.values()) >= 4 and not all(early.values())
    for k, (last, block_end) in out_at.items():
        assert (last == block_end) == (close_early and early[k]), (k, last, block_end)
