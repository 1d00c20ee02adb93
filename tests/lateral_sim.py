"""Strain of a cornering tire for the lateral tests and bench: the in-plane FRTM of the
combined-slip patch plus the band's lateral bending at each rosette's offset.

Not the simulator (lat-plumb owns ``simulator/``): a steady state at constant speed, written
with the physics functions directly, so the estimator's tests can vary what the simulator
does not (a rosette off its cross-section, another tire than the fit's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from itire.physics import frtm
from itire.physics import lateral as lat
from itire.records import StrainRecord
from itire.tire import TireParams

GRID = 16384


@dataclass(frozen=True, slots=True)
class Truth:
    fz_n: float
    fx_n: float
    fy_n: float
    mz_nm: float
    slip_angle_rad: float


def simulate_corner(
    tire: TireParams,
    fz_n: float,
    fx_n: float,
    alpha_rad: float,
    *,
    speed_kmh: float = 40.0,
    rate_hz: float = 1000.0,
    noise_ue: float = 1.0,
    revolutions: int = 6,
    seed: int = 0,
    offsets_m: dict[str, float] | None = None,
    mounts_rad: dict[str, float] | None = None,
    strain_modes: int = 400,
    start_phase: float | None = None,
) -> tuple[StrainRecord, Truth]:
    """A record of ``revolutions`` turns (``r1``'s angle in ``angle_rad``) and the applied truth.

    ``offsets_m``: ISO y of each rosette (default r1 +30 mm, r2 -30 mm, r3 0, a left wheel);
    ``mounts_rad``: the true mount angles (default r1, r2 at 0 and r3 at 123.75 deg).
    """
    offsets = offsets_m or {"r1": 0.030, "r2": -0.030, "r3": 0.0}
    mounts = mounts_rad or {"r1": 0.0, "r2": 0.0, "r3": math.radians(123.75)}
    V = speed_kmh / 3.6
    patch = lat.lateral_patch(tire, fz_n, fx_n, alpha_rad, speed_mps=V)
    loads = patch.contact_loads()
    table = frtm.modal_table(tire, V / tire.R, strain_modes)
    a, b = frtm.strain_fourier(table, loads.phi0, loads.Qv, loads.Qw, "bending")
    inplane = frtm.grid_from_fourier(a * 1e6, b * 1e6, GRID)
    rng = np.random.default_rng(seed)
    phase = float(rng.uniform(0, 2 * math.pi)) if start_phase is None else start_phase
    t_total = revolutions * 2 * math.pi * tire.R / V
    n = int(t_total * rate_hz)
    t = np.arange(n) / rate_hz
    ang = -math.pi + phase / 100.0 + V * t / tire.R  # r1's angle from the patch centre
    cols, names = [], []
    for name, z in offsets.items():
        grid = inplane + lat.lateral_strain_grid_ue(tire, patch, GRID, z, speed_mps=V)
        eps = frtm.sample_periodic(grid, ang + mounts[name])
        cols.append(eps + noise_ue * rng.standard_normal(n))
        names.append(f"{name}.circ")
    wrapped = (ang + math.pi) % (2 * math.pi) - math.pi
    rec = StrainRecord(t, np.column_stack(cols), tuple(names), wrapped, "lateral_sim")
    return rec, Truth(fz_n, patch.fx_n, patch.fy_n, patch.mz_nm, alpha_rad)
