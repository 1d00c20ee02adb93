"""The DAQ's time base across steps of the host's wall clock (itire.daq.clock)."""

from __future__ import annotations

import numpy as np
import pytest

from itire.daq.clock import WallClockSteps


@pytest.mark.parametrize("step", [3600.0, -3600.0, 0.3, -0.3])
def test_a_step_of_the_wall_clock_is_removed_from_frames_and_host_time(step):
    c = WallClockSteps()
    base = 1.7e9
    t_step = 10.0  # monotonic seconds at which the wall clock is stepped
    mono = np.arange(0.0, 20.0, 0.001)  # one frame per ms, stamped with the wall clock
    wall = base + mono + np.where(mono >= t_step, step, 0.0)
    out = []
    for k in range(0, mono.size, 25):  # batches of 25 ms, read after their last frame
        m = mono[k + 24] + 0.0005
        w = base + m + (step if m >= t_step else 0.0)
        now = c.now(w, m)
        assert now == pytest.approx(base + m, abs=1e-6)  # host time without the step
        out.append(c.correct(wall[k : k + 25], m))
    np.testing.assert_allclose(np.concatenate(out), base + mono, atol=1e-6)
    assert c.steps == [pytest.approx(step, abs=1e-6)]


def test_slewing_is_followed_not_taken_for_a_step():
    c = WallClockSteps()
    for k in range(2000):  # 500 ppm for 100 s: 50 ms in all, 25 us per read
        m = 0.05 * k
        c.now(1.7e9 + m * (1 + 5e-4), m)
    assert c.steps == [] and c.correction == 0.0


def test_frames_stamped_before_a_step_and_read_after_it_keep_the_old_clock():
    c = WallClockSteps()
    c.now(1000.0, 0.0)
    c.now(1000.0 + 3600.0 + 1.0, 1.0)  # the step seen by a host-time read, before the batch
    queued = np.array([1000.9, 1000.95, 4601.0])  # two stamped before the step, one after
    np.testing.assert_allclose(c.correct(queued, 1.0), [1000.9, 1000.95, 1001.0])
