"""A tau basis shaped like the brush stress (a prototype, not used by the fitter): what it would give.

    python bench/bench_breakaway.py            # 90 km/h 2 kHz noise-free: truth check, bias and bound
    python bench/bench_breakaway.py --laws     # other pressure laws (mismatch suite's), noise-free
    python bench/bench_breakaway.py --noisy    # 90 km/h 2 kHz, 1 ue, 2 seeds: rms and time

The FRTM-fit's Legendre tangential stress cannot follow the brush model's jump from static to
sliding friction where adhesion ends (``docs/estimator-bound.md``). This prototype replaces it by
``P_0, P_1`` plus a step ``H(u - u_b)`` and a kink ``(u - u_b) H(u - u_b)`` (``u = phi / phi_r``)
at a breakaway point ``u_b``, a third nonlinear unknown: exact for the brush stress of a
parabolic pressure with a linear adhesion part. Their strain comes from a kernel: the ring is
rotationally symmetric, so the strain of a tangential load spread from ``phi_b`` to ``phi_r`` is
a difference of antiderivatives of one point-load response (``Kernel``: 1-D tables per speed
instead of one (phi_r grid x angle) table per column). The search is scipy's least_squares over
``(phi_r, theta_c, u_b)`` with the linear unknowns projected out, from the fitter's patch.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

import numpy as np
from bench_estimator_speed import LOADS, TIRE, _AtNoise, bound_at, scenario
from scipy.optimize import least_squares

from itire.estimator import frtm_fit as ff
from itire.estimator.metrics import match_truth
from itire.estimator.segmentation import segment_record
from itire.physics import frtm
from itire.physics.contact import ContactParams, bristle_stiffness, line_loads
from itire.records import Revolution
from itire.simulator.generate import simulate
from itire.simulator.scenario import KMH, MeasurementParams

EXTEND = 0.8  # the antiderivatives cover [-pi - EXTEND, pi + EXTEND] (patch angles < EXTEND)


class Kernel:
    """Antiderivatives of the point-load strain response at one speed: ``K[k](psi)`` of
    ``psi^j (g_v cos psi - g_w sin psi)`` (k = 2j) and ``psi^j (g_v sin psi + g_w cos psi)``
    (k = 2j + 1), j = 0, 1; ``g_v``, ``g_w`` the strain (ue) at ``psi`` of a unit tangential /
    radial point load at 0."""

    def __init__(self, tire, omega: float, n_modes: int = 400, m: int = 4096) -> None:
        table = frtm.modal_table(tire, omega, n_modes)
        one = np.array([[1.0, 0.0]])
        al, be = ff._fourier_many(table, np.array([0.0]), one, one[:, ::-1], "bending")
        g = ff._grid_many(al, be, m) * 1e6  # (m, 2)
        h = 2 * math.pi / m
        k0 = int(math.ceil((math.pi + EXTEND) / h))
        j = np.arange(-k0, k0 + 1)
        psi = j * h
        gv, gw = g[j % m, 0], g[j % m, 1]
        c, s = np.cos(psi), np.sin(psi)
        integrand = np.array([gv * c - gw * s, gv * s + gw * c])
        integrand = np.concatenate([integrand, psi * integrand])
        steps = 0.5 * (integrand[:, 1:] + integrand[:, :-1]) * h
        self.K = np.concatenate([np.zeros((4, 1)), np.cumsum(steps, axis=1)], axis=1)
        self.psi0, self.h = float(psi[0]), h

    def _at(self, x: np.ndarray) -> np.ndarray:
        u = (x - self.psi0) / self.h
        i = np.floor(u).astype(int)
        f = u - i
        return self.K[:, i] * (1 - f) + self.K[:, i + 1] * f

    def columns(self, theta: np.ndarray, phi_r: float, u_b: float) -> np.ndarray:
        """(n, 2): strain of ``tau = H(u - u_b)`` and ``(u - u_b) H(u - u_b)`` (N/m)."""
        pb = u_b * phi_r
        d = self._at(theta - pb) - self._at(theta - phi_r)
        c, s = np.cos(theta), np.sin(theta)
        m0, m1 = c * d[0] + s * d[1], c * d[2] + s * d[3]
        return np.column_stack([m0, ((theta - pb) * m0 - m1) / phi_r])


def design(model, kern, theta, omega, phi_r, theta_c, u_b, nl: int = 2) -> np.ndarray:
    th = (theta - theta_c + math.pi) % (2 * math.pi) - math.pi
    B = model.basis(phi_r, th, omega=omega)[:, : 1 + nl]
    return np.column_stack([B, kern.columns(th, phi_r, u_b), np.ones(len(theta))])


def fx_of(model, phi_r, u_b, coef, nl: int = 2) -> float:
    R = model.tire.R
    fx = float(model.fx_coefficients(phi_r)[:nl] @ coef[1 : 1 + nl])
    return fx - R * phi_r * (1 - u_b) * coef[1 + nl] - R * phi_r * (1 - u_b) ** 2 / 2 * coef[2 + nl]


def fit_breakaway(model, kern, rev: Revolution, start, nl: int = 2):
    """``(phi_r, theta_c, u_b)``, the linear coefficients and the RSS, from ``start``'s patch
    (``u_b`` first on a grid of 25)."""
    theta, y = rev.theta_rad, rev.strain_ue
    omega = 2 * math.pi / rev.dt_turn_s

    def res(p):
        A = design(model, kern, theta, omega, p[0], p[1], p[2], nl)
        return y - A @ np.linalg.lstsq(A, y, rcond=None)[0]

    costs = [
        (float(res([start[0], start[1], ub]) @ res([start[0], start[1], ub])), ub)
        for ub in np.linspace(-0.9, 0.97, 25)
    ]
    ub0 = min(costs)[1]
    sol = least_squares(
        res, [start[0], start[1], ub0], bounds=([0.03, -0.2, -0.98], [0.45, 0.2, 0.995]),
        x_scale=[0.01, 0.005, 0.05], xtol=1e-10, ftol=1e-12, gtol=1e-12, diff_step=1e-4,
    )  # fmt: skip
    p = sol.x
    A = design(model, kern, theta, omega, p[0], p[1], p[2], nl)
    c = np.linalg.lstsq(A, y, rcond=None)[0]
    return p, c, float(sol.fun @ sol.fun)


def bound(model, kern, rev, p, c, nl: int = 2) -> tuple[float, float]:
    """Cramer-Rao bound (N, 1 ue) of Fz and Fx at ``p``, every parameter free (finite differences)."""
    theta, omega = rev.theta_rad, 2 * math.pi / rev.dt_turn_s
    cols = [design(model, kern, theta, omega, *p, nl)]
    for k, eps in enumerate((1e-6, 1e-6, 1e-5)):
        dp, dm = np.array(p, float), np.array(p, float)
        dp[k] += eps
        dm[k] -= eps
        d = design(model, kern, theta, omega, *dp, nl) - design(model, kern, theta, omega, *dm, nl)
        cols.append((d @ c / (2 * eps))[:, None])
    J = np.column_stack(cols)
    g = np.zeros(J.shape[1])
    base = fx_of(model, p[0], p[2], c, nl)
    for k in range(len(c)):
        cc = c.copy()
        cc[k] += 1e-3
        g[k] = (fx_of(model, p[0], p[2], cc, nl) - base) / 1e-3
    for k, idx in ((0, len(c)), (2, len(c) + 2)):
        pp = list(p)
        pp[k] += 1e-7
        g[idx] = (fx_of(model, pp[0], pp[2], c, nl) - base) / 1e-7
    E = np.zeros((J.shape[1], 2))
    E[0, 0], E[:, 1] = 1.0, g
    X = np.linalg.solve(J.T @ J, E)
    fz, fx = np.sqrt((E * X).sum(axis=0))
    return float(fz), float(fx)


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def noise_free_row(v: int = 90, fs: float = 2000.0) -> None:
    sc = scenario(v, fs, 1.0)
    ideal = simulate(replace(sc, measurement=MeasurementParams(ideal=True)), seed=0)
    revs = segment_record(ideal.record, ["r1.circ"])["r1.circ"]
    model = ff.fit_model(TIRE)
    kern = Kernel(TIRE, 2 * math.pi / revs[1].dt_turn_s)
    print(f"{v} km/h {fs / 1000:g} kHz, noise-free; at the true patch (centre 0): Fz error rms, N")
    print(f"{'level':>16} | {'true tau':>8} {'6 Legendre':>10} {'breakaway':>9} | sliding")
    for k, (fz, slip) in enumerate(LOADS[:3]):
        e = {"true": [], "leg": [], "brk": []}
        for r in revs[12 * k + 1 : 12 * k + 12]:
            t = ideal.truth[
                int(np.searchsorted([x.t_start_s for x in ideal.truth], r.t_peak_s, side="right")) - 1
            ]
            omega = 2 * math.pi / r.dt_turn_s
            L = line_loads(t.fz_n, slip, 0.8, 0.6, None, TIRE, ContactParams())
            table = frtm.modal_table(TIRE, omega, 400)
            qv, qw = (L.tau * np.cos(L.phi0) * L.dphi)[:, None], (L.tau * np.sin(L.phi0) * L.dphi)[:, None]
            al, be = ff._fourier_many(table, L.phi0, qv, qw, "bending")
            g = np.append(ff._grid_many(al, be, 4096)[:, 0] * 1e6, 0.0)
            g[-1] = g[0]
            x = (r.theta_rad % (2 * math.pi)) * 4096 / (2 * math.pi)
            i = np.floor(x).astype(int)
            tau_col = g[i] * (1 - (x - i)) + g[i + 1] * (x - i)
            B = model.basis(L.phi_r, r.theta_rad, omega=omega)
            one = np.ones(len(r.theta_rad))
            ub = (L.phi0[np.argmax(L.sliding)] - 0.5 * L.dphi) / L.phi_r if L.sliding.any() else 1.0
            for key, A in (
                ("true", np.column_stack([B[:, 0], tau_col, one])),
                ("leg", np.column_stack([B[:, :7], one])),
                ("brk", design(model, kern, r.theta_rad, omega, L.phi_r, 0.0, ub)),
            ):
                e[key].append(np.linalg.lstsq(A, r.strain_ue, rcond=None)[0][0] - t.fz_n)
        print(
            f"{f'{fz:.0f} N / {slip:+.3f}':>16} | {rms(e['true']):>8.3f} {rms(e['leg']):>10.3f} "
            f"{rms(e['brk']):>9.3f} | {L.sliding_fraction:.3f}"
        )
    fitter = _AtNoise(5, 1.0)
    cur, brk = [], []
    for r in revs:
        est = fitter.estimate(r)
        t = ideal.truth[match_truth(est, ideal.truth)]
        f = fitter.last_fit
        nl, nz = fitter.terms_for(r, t.patch_half_angle_rad), fitter.fz_terms_for(r, t.patch_half_angle_rad)
        b = bound_at(fitter.model, r, r.strain_ue, t.patch_half_angle_rad, 0.0, nl, 1.0)
        bz = bound_at(fitter.model, r, r.strain_ue, t.patch_half_angle_rad, 0.0, nz, 1.0)[0]
        cur.append(
            (
                est.fz_n - t.fz_n,
                bz,
                est.fx_n - t.fx_n,
                b[1],
                est.patch_half_angle_rad / t.patch_half_angle_rad - 1,
            )
        )
        p, c, _ = fit_breakaway(fitter.model, kern, r, (f.phi_r, f.theta_c))
        bb = bound(fitter.model, kern, r, p, c)
        brk.append(
            (
                c[0] - t.fz_n,
                bb[0],
                fx_of(fitter.model, p[0], p[2], c) - t.fx_n,
                bb[1],
                p[0] / t.patch_half_angle_rad - 1,
            )
        )
    print("fitted, 48 revolutions (rms): Fz bias, its bound at 1 ue, Fx bias, its bound, phi_r bias")
    for name, a in (("FrtmFitter", cur), ("breakaway", brk)):
        x = np.sqrt(np.mean(np.square(a), axis=0))
        print(
            f"{name:>10}: Fz {x[0]:.3f} / {x[1]:.3f} N, Fx {x[2]:.3f} / {x[3]:.3f} N, "
            f"phi_r {100 * x[4]:.2f} %"
        )


def patch_loads(fz, phi_r, shape="parabolic", slip=0.02, mu_s=0.8, mu_d=0.6, points=100, kappa=0.0):
    """Line loads of a patch with another pressure shape (as tests/test_est_mismatch.py)."""
    dphi = 2 * phi_r / points
    phi0 = -phi_r + (np.arange(points) + 0.5) * dphi
    x = phi0 / phi_r
    q = {"parabolic": 1 - x**2, "flat": 1 - x**4, "peaked": (1 - x**2) ** 2}[shape] * (1 + kappa * x)
    q = q * fz / (TIRE.R * dphi * q.sum())
    tau = (-phi_r - phi0) * bristle_stiffness(TIRE, ContactParams()) * slip
    tau = np.where(np.abs(tau) > mu_s * q, -mu_d * q * np.sign(slip), tau)
    c, s = np.cos(phi0), np.sin(phi0)
    return phi0, tau * c * dphi, (q / c + tau * s) * dphi, float(-TIRE.R * dphi * tau.sum())


def laws() -> None:
    print(
        "other pressure laws, 700 N, 0.18 rad, +0.02 slip unless stated, noise-free, 8 revolutions: "
        "mean error"
    )
    print("(Fz in %, Fx in % of Fz), the fitter against the breakaway basis")
    for speed in (30, 90):
        v = speed * KMH
        T = 2 * math.pi * TIRE.R / v
        table = frtm.modal_table(TIRE, 2 * math.pi / T, 400)
        kern = Kernel(TIRE, 2 * math.pi / T)
        for kw in (
            {},
            {"shape": "flat"},
            {"shape": "peaked"},
            {"kappa": 0.5},
            {"slip": 0.003},
            {"mu_s": 0.6},
        ):
            phi0, Qv, Qw, fx_true = patch_loads(700.0, 0.18, **kw)
            rng = np.random.default_rng(0)
            fitter = _AtNoise(5, 1.0)
            a, b = [], []
            for k in range(8):
                t = (np.arange(int(T * 1000.0)) + rng.uniform()) / 1000.0
                theta = 2 * math.pi * t / T - math.pi
                eps = frtm.strain(table, theta, phi0, Qv, Qw) * 1e6
                r = Revolution(k, "r1.circ", t + k * T, eps, theta, k * T + T / 2, T, True)
                est = fitter.estimate(r)
                p, c, _ = fit_breakaway(
                    fitter.model, kern, r, (fitter.last_fit.phi_r, fitter.last_fit.theta_c)
                )
                a.append((est.fz_n / 700 - 1, (est.fx_n - fx_true) / 700))
                b.append((c[0] / 700 - 1, (fx_of(fitter.model, p[0], p[2], c) - fx_true) / 700))
            a, b = 100 * np.mean(a, axis=0), 100 * np.mean(b, axis=0)
            print(
                f"{speed:>4} km/h {str(kw or 'parabolic'):>20}: FrtmFitter Fz {a[0]:+.3f} Fx {a[1]:+.3f} | "
                f"breakaway Fz {b[0]:+.3f} Fx {b[1]:+.3f}"
            )


def noisy(v: int = 90, fs: float = 2000.0, seeds: int = 2) -> None:
    sc = scenario(v, fs, 1.0)
    ideal = simulate(replace(sc, measurement=MeasurementParams(ideal=True)), seed=0)
    kern = None
    out, dt = [], 0.0
    for seed in range(seeds):
        revs = segment_record(simulate(sc, seed=seed).record, ["r1.circ"])["r1.circ"]
        kern = kern or Kernel(TIRE, 2 * math.pi / revs[1].dt_turn_s)
        fitter = _AtNoise(5, 1.0)
        for r in revs:
            est = fitter.estimate(r)
            t = ideal.truth[match_truth(est, ideal.truth)]
            t0 = time.perf_counter()
            p, c, _ = fit_breakaway(fitter.model, kern, r, (fitter.last_fit.phi_r, fitter.last_fit.theta_c))
            dt += time.perf_counter() - t0
            out.append(
                (
                    est.fz_n - t.fz_n,
                    c[0] - t.fz_n,
                    est.fx_n - t.fx_n,
                    fx_of(fitter.model, p[0], p[2], c) - t.fx_n,
                )
            )
    x = np.sqrt(np.mean(np.square(out), axis=0))
    print(
        f"{v} km/h {fs / 1000:g} kHz, 1 ue, {len(out)} revolutions: Fz rms FrtmFitter {x[0]:.3f} N, "
        f"breakaway {x[1]:.3f} N; Fx {x[2]:.3f}, {x[3]:.3f} N; breakaway fit "
        f"{dt / len(out) * 1e3:.1f} ms a revolution"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laws", action="store_true", help="other pressure laws, noise-free")
    ap.add_argument("--noisy", action="store_true", help="90 km/h 2 kHz at 1 ue, 2 seeds")
    args = ap.parse_args()
    if args.laws:
        laws()
    elif args.noisy:
        noisy()
    else:
        noise_free_row()
