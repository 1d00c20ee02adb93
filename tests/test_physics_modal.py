"""Modal-table facts that docs/physics.md relies on (section 0): checked on Table 2's ring."""

from __future__ import annotations

import math

import numpy as np
import pytest

from itire.physics import frtm
from itire.physics.contact import ContactParams, line_loads
from itire.tire import TireParams

TIRE = TireParams()


def test_undamped_deflection_does_not_depend_on_speed():
    """Without damping the Omega^2 terms cancel in M_n - G_n: the same strain at 0, 10 and 100 km/h."""
    assert TIRE.cw == TIRE.cv == 0
    loads = line_loads(500.0, 0.02, 0.8, 0.55, None, TIRE, ContactParams())
    coeffs = [
        frtm.strain_fourier(frtm.modal_table(TIRE, v / 3.6 / TIRE.R, 400), loads.phi0, loads.Qv, loads.Qw)
        for v in (0.0, 10.0, 100.0)
    ]
    scale = np.max(np.abs(coeffs[0][0]))
    for alpha, beta in coeffs[1:]:
        assert np.max(np.abs(alpha - coeffs[0][0])) < 1e-9 * scale
        assert np.max(np.abs(beta - coeffs[0][1])) < 1e-9 * scale


def test_a_damped_ring_lags_with_speed():
    """The check above can fail: with damping, gamma_n grows with Omega."""
    tire = TIRE.with_(cw=100.0, cv=100.0)
    slow = frtm.modal_table(tire, 1.0 / tire.R, 50)
    fast = frtm.modal_table(tire, 14.0 / tire.R, 50)
    assert np.all(slow.ngamma[1:] > 0) and np.all(fast.ngamma[1:] > slow.ngamma[1:])


@pytest.mark.parametrize("omega", [0.0, 12.0, 60.0])
def test_mode_one_is_the_sidewall_stiffness(omega):
    """For n = 1, M_1 - G_1 = k_w + k_v: A_11 = 1 / (pi (k_w + k_v)), whatever the speed."""
    t = frtm.modal_table(TIRE, omega, 4)
    assert t.A1[1] == pytest.approx(1.0 / (math.pi * (TIRE.kw + TIRE.kv)), rel=1e-12)


def test_constant_mode_uses_the_two_pi_normalisation():
    """n = 0: k_0 = sigma0 A / R^2 - p0 b / R + k_v (the hoop force, not sigma0) and 1 / (2 pi)."""
    t = frtm.modal_table(TIRE, 0.0, 4)
    k0 = frtm.hoop_force(TIRE, 0.0) / TIRE.R**2 - TIRE.p0 * TIRE.b / TIRE.R + TIRE.kv
    assert t.A1[0] == pytest.approx(1.0 / (2.0 * math.pi * abs(k0)), rel=1e-12)
