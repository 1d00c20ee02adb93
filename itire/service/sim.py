"""Simulated sensor nodes on a bus, in the service's process (for ``itire demo``, ``itire run --simulate``,
the service tests and ``bench/bench_e2e.py``).

:class:`SimulatedNodes` simulates one scenario per wheel (:func:`itire.simulator.generate.simulate`),
turns each into the node's CAN frames (:func:`itire.simulator.node.node_frames`, node id from the
wheel's configuration), optionally cuts a *silent period* out of a node's stream (a sensor
fault: the node says nothing for a while, so the DAQ reports a gap and a silent node), merges
the nodes' frames in time order and publishes them from a thread, paced at ``speed`` x real
time (:func:`itire.simulator.node.publish`). A failure of the thread is kept and re-raised by
:meth:`check`; :attr:`done` is set when the last frame was sent.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class NodePlan:
    """One simulated node: a scenario for a wheel, optional silence ``(t0, t1)`` in scenario seconds."""

    wheel: str
    scenario: object  # itire.simulator.scenario.Scenario
    node: int
    seed: int = 0
    silent: tuple[float, float] | None = None


def build_frames(plans: list[NodePlan]):
    """``(FrameSet merged in time order, {wheel: SimulationResult})``."""
    from itire.simulator.generate import simulate
    from itire.simulator.node import FrameSet, node_frames

    sets, results = [], {}
    for p in plans:
        res = simulate(p.scenario, seed=p.seed)
        results[p.wheel] = res
        fr = node_frames(res, node=p.node)
        if p.silent is not None:
            keep = (fr.t < p.silent[0]) | (fr.t >= p.silent[1])
            fr = FrameSet(fr.t[keep], fr.ids[keep], fr.data[keep], fr.dlc[keep])
        sets.append(fr)
    width = max(s.data.shape[1] for s in sets)
    t = np.concatenate([s.t for s in sets])
    order = np.argsort(t, kind="stable")
    data = np.zeros((t.shape[0], width), np.uint8)
    row = 0
    for s in sets:
        data[row : row + len(s), : s.data.shape[1]] = s.data
        row += len(s)
    merged = FrameSet(
        t=t[order],
        ids=np.concatenate([s.ids for s in sets])[order],
        data=data[order],
        dlc=np.concatenate([s.dlc for s in sets])[order],
    )
    return merged, results


class SimulatedNodes:
    """Publish the frames of ``plans`` on ``bus`` from a thread (see the module docstring)."""

    def __init__(self, bus, plans: list[NodePlan], speed: float = 1.0, paced: bool = True) -> None:
        self.bus = bus
        self.frames, self.results = build_frames(plans)
        self.speed = float(speed)
        self.paced = paced
        self.done = threading.Event()
        self.exception: BaseException | None = None
        self._stop = threading.Event()
        self.stats = None
        self._thread = threading.Thread(target=self._run, name="itire-sim-node", daemon=True)

    @property
    def duration_s(self) -> float:
        """Scenario seconds of the merged stream."""
        return float(self.frames.t[-1] - self.frames.t[0]) if len(self.frames) else 0.0

    def start(self) -> SimulatedNodes:
        self._thread.start()
        return self

    def _run(self) -> None:
        from itire.simulator.node import publish

        try:
            self.stats = publish(self.bus, self.frames, paced=self.paced, speed=self.speed, stop=self._stop)
        except BaseException as exc:
            log.exception("simulated node failed")
            self.exception = exc
        finally:
            self.done.set()

    def check(self) -> None:
        if self.exception is not None:
            raise RuntimeError(f"simulated node failed: {self.exception!r}") from self.exception

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
