"""FRTM-fit: per-revolution least-squares inversion of the damped, speed-dependent FRTM.

The model (``docs/estimator.md`` has the derivation and the figures)
    For a fixed contact patch the strain of Eq. 14 (or the printed Eq. 15) is linear in the
    line loads. One revolution is parametrised by

    * linear unknowns: the normal load ``Fz`` (parabolic pressure of Eq. 9, including its
      ``1/cos(phi)`` factor, normalised so that ``R sum(q_z dphi) = Fz``), the tangential
      stress ``tau(phi) = sum_j c_j P_j(phi / phi_r)`` (Legendre; the model holds
      :data:`N_LEGENDRE` = 7 terms, a revolution gets 3-6 by its samples across the patch and
      its channel's noise, :meth:`FrtmFitter.terms_for`, and a quiet channel's Fz 7 from 5.5-9
      samples, :meth:`FrtmFitter.fz_terms_for`; it enters Eq. 9 as
      ``q_w += tau sin(phi)``, ``q_v = tau cos(phi)``) and a DC strain offset;
    * nonlinear unknowns: the patch half-angle ``phi_r`` and the patch-centre angle
      ``theta_c`` (the sample angles are ``theta - theta_c`` from the patch centre).

    ``Fx = -R sum(tau dphi)`` (> 0 traction), ``-2 R phi_r c_0`` for the Legendre basis.

Damping and speed
    With damping the modal response of mode n is ``1 / (pi (D_n + i C_n))`` with
    ``D_n = M_n - G_n`` (independent of Omega: the centrifugal Omega^2 terms of the hoop
    force, of ``k_n`` and of the gyroscopic term cancel) and ``C_n = n Omega (cv + cw n^2)``:
    a phase lag ``gamma_n`` and a smaller amplitude, growing with Omega. The unit responses
    are therefore tabulated per angular speed on the nodes ``Omega_k = k h``
    (:class:`FitModel`, built lazily, a few kept per model) and interpolated linearly in
    Omega at the revolution's own ``Omega = 2 pi / dt_turn``. Per mode the response is
    ``H_n(Omega) = 1 / (1 + i Omega nu_n)`` times the undamped one, ``nu_n = (C_n / Omega) / D_n``;
    ``|d^2 H_n / d Omega^2| <= 2 nu_n^2``, so linear interpolation errs by at most
    ``(h^2 / 4) sum_n nu_n^2 |eps_n|`` (``eps_n`` the undamped mode amplitudes of the unit
    response). ``h`` is chosen so that this bound is :data:`SPEED_TOL` (1e-5) of the peak
    unit strain (:func:`speed_step`); an undamped tire has one node and no interpolation.
    The same modal table (``itire.physics.frtm.modal_table`` at the node's Omega) is what the
    simulator uses at the segment's speed, centrifugal terms included.

Tire and pressure
    :func:`fit_model` caches one model per (tire, strain model, modes, Legendre terms);
    the tire's ``p0`` is first rounded to :data:`P0_QUANTUM_PA` (0.005 bar), so a live
    pressure maps to a small set of models; the rounding costs at most ~0.2 % of Fz and
    ~0.03 % of Fx (half a quantum, 250 Pa, on the Table 2 tire at 1 bar: 500 Pa measured
    -0.42 % Fz, -0.06 % Fx; ``docs/estimator.md``). A model node holds ~15.5 MB (float32
    tables, :data:`TABLE_DTYPE`, 7 terms: 8 unit loads; 13.6 MB with 6); :data:`MAX_NODES` per
    model and six models are kept (``bench/bench_estimator_memory.py``).

Search
    Variable projection: for given ``(phi_r, theta_c)`` the linear unknowns come from one
    small linear least-squares problem; a damped Newton search on the two nonlinear unknowns
    minimises the projected residual with its exact Hessian (the Golub-Pereyra Jacobian plus
    the second-order term ``r^T d2A c``, which in ``phi_r`` is as large as ``J^T J`` or
    larger: Gauss-Newton overshot and zig-zagged), backtracking along a failed step to the
    minimum of a parabola, and stops when the predicted decrease left is at most
    :data:`STOP_FRACTION` of the residual variance (``docs/estimator.md`` section 1.1). A warm
    start after a load change rescales ``phi_r`` by ``sqrt(Fz)`` first. The cold
    start searches ``theta_c`` over the whole revolution (a coarse grid plus the strain
    maximum) and then ``phi_r``. A search that stalls without meeting its first-order test
    or ends on a ``phi_r`` bound is not converged.

Warm starts and the patch-centre prior
    A two-stage search (few samples across the patch) starts its first stage where the
    previous revolution's first stage ended (``FitResult.contact_phi_r``, ``contact_theta_c``),
    not at its polished patch, which can lie far up the uniform-tau cost; a quiet channel's
    polish (a 5-term search, 6 terms) starts at its first stage's end plus where a recent
    revolution's polish at that patch went from its own (:meth:`FrtmFitter._polish_offset`); its
    first stage ends on an unevaluated Newton step (:data:`SEARCH_NEWTON`), its polish steps at
    most :data:`POLISH_STEP_MAX_CELLS` of the ``phi_r`` grid and ends on a Newton step evaluated but not
    tested (:data:`QUIET_NEWTON_END`), and its 7-term Fz fit steps at most :data:`FZ_STEP_MAX_CELLS`
    (``docs/fit-performance.md``). With an angle
    reference, :meth:`FrtmFitter.centre_prior` adds a Gaussian prior on ``theta_c``
    (:class:`CentrePrior`, :data:`CENTRE_PRIOR_SD_RAD` = 0.5 deg) centred on the median patch
    centre of the channel's recent good revolutions: the search minimises
    ``RSS + noise^2 ((theta_c - centre) / sd)^2``. At 1 kHz and 120 km/h (~2 samples across
    the patch, 5 ue) it cuts the revolutions fitted at a patch > 0.01 rad off from ~6 % to ~1 %
    (``tests/test_est_search.py``; ``docs/topspeed.md``).

Uncertainty and misfit
    The full Jacobian ``J`` of the model with respect to all fitted parameters (Fz, tau
    coefficients, offset, phi_r, theta_c) gives ``Cov = s^2 (J^T J)^-1`` (by blocks, from the
    search's own solve: the nonlinear block's Schur complement) with ``s^2`` the
    residual variance ``RSS / (n - p)``; ``FitResult.fz_sd_n`` and ``fx_sd_n`` are its Fz row
    and the propagated Fx. The estimate's ``fz_sd_n``, ``fx_sd_n`` add the fit's own
    resolution in quadrature (:meth:`FrtmFitter.model_sd`). The noise level ``noise_ue`` is
    measured from the residual away from the patch (second differences, which a smooth model
    error barely reaches); ``misfit`` is the reduced chi-square ``RSS / ((n - p) noise^2)``
    against the noise level pooled over the channel's recent revolutions. ``FLAG_POOR_FIT``
    is set when the residual variance exceeds the F-distribution's ``1 - MISFIT_ALPHA``
    quantile times ``noise^2`` plus a model tolerance ``(MODEL_TOL * peak-to-peak)^2``
    (0.05 %: the 5-term tangential stress does not follow a brush model's adhesion/sliding
    kink exactly, ~0.6 ue rms on paper test 1). With an angle reference, a patch centre more
    than :data:`MOUNT_TOL_RAD` from where the layout puts it (a rosette off its mount angle)
    sets it too, and so does a revolution flagged ``saturated`` (clipped samples break the
    linear strain model).

There is no fixed sample minimum: a revolution with more samples than parameters is fitted,
and its uncertainty says what the samples support. The contact length (the chord
``2 R sin(phi_r)``, m) comes from a fit in which ``phi_r`` is identifiable: with many
samples across the patch the full one (5 tau terms, ~1 % rms at 5 ue; a quiet channel's
forces are then polished with 6, :meth:`FrtmFitter.stages_for`); with fewer than
:data:`FEW_PATCH_SAMPLES`, where ``phi_r`` trades off against the tau terms (5 % rms at
90 km/h with 3 terms), the nonlinear search first uses a uniform tau (:data:`CONTACT_TERMS`,
``search_terms``): the contact length comes from there, and the 3-term search continues
from that patch for the forces (it also keeps the search out of the wrong basin).
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict, deque
from dataclasses import dataclass, replace
from functools import lru_cache
from statistics import median  # of <= NOISE_POOL floats: ~20 times cheaper than np.median's call

import numpy as np
from scipy.linalg.lapack import dposv as _posv
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dpotrs as _potrs
from scipy.special import fdtri

from itire.errors import EstimationError
from itire.physics import frtm
from itire.records import FLAG_NOT_CONVERGED, FLAG_POOR_FIT, FLAG_SATURATED, FLAG_SHORT, Estimate, Revolution
from itire.tire import TireParams

TWO_PI = 2.0 * math.pi
N_LEGENDRE = 7  # tangential-stress terms of the default model (FrtmFitter.terms_for picks 3-6, Fz up to 7)
P0_QUANTUM_PA = 500.0  # fit models are built for p0 rounded to 0.005 bar
SPEED_TOL = 1e-5  # Omega-interpolation error bound, fraction of the peak unit strain
MAX_NODES = 4  # speed nodes kept per model (least recently used dropped)
NOISE_MARGIN_RAD = 0.25  # residual samples beyond phi_r + this from the centre measure the noise
MISFIT_ALPHA = 0.002  # false-alarm probability of the chi-square test under a right model
MOUNT_TOL_RAD = math.radians(2.5)  # angle-referenced patch centre farther than this: poor fit
STALL_FRACTION = 1.0  # a search that cannot improve is converged if <= this x s^2 is left
STOP_FRACTION = 0.02  # converged once the predicted decrease of the cost left is <= this x s^2
# the two-stage search (few samples across the patch): its first stage gives the polish's start
# and the contact length (stopped within ~0.3 sigma: <= 5 % more rms in quadrature, measured
# none), the polish the forces (~0.22 sigma, <= 2.5 %): 1.2 fewer evaluations of ~9 at 120 km/h
SEARCH_STOP = 0.1
POLISH_STOP = 0.05
# a quiet channel's first stage (5 terms, >= 12 samples across the patch) stops on the Newton step,
# unevaluated, once the decrease left is <= this x s^2 (within ~2.8 sigma): one evaluation fewer
# where it is 2-8 (2.0 before: the step's end within ~0.2 sigma of the stage's minimum; at 8 the
# contact length's rms error 1.18 -> 1.20 % at 10 km/h 1 kHz, 1.25 -> 1.28 % at 30 km/h 2 kHz, the
# forces unchanged: docs/fit-performance.md section 9)
SEARCH_NEWTON = 8.0
# ... and its polish (6 terms) steps at most this many phi_r grid steps in phi_r (0.001 rad): from
# the first stage's end the 6-term cost is indefinite or flat in phi_r, and its (Gauss-)Newton
# steps overshot the minimum (~0.001-0.005 rad away) by 2-10 times, each a failed evaluation
POLISH_STEP_MAX_CELLS = 0.25
# ... and ends on its Newton step once the decrease left is <= this x s^2 (the step within that cap):
# the step's end evaluated (coefficients, residual and uncertainty exact there) but not tested for
# convergence (no second derivatives, no gradient; docs/fit-performance.md section 9)
QUIET_NEWTON_END = 0.5
# a quiet channel's 7-term Fz fit (fz_terms) steps at most this many phi_r grid steps in phi_r
# (0.002 rad): at 5.5-9 samples across the patch its cost is flat or indefinite in phi_r at the
# 6-term fit's end, where it starts (90 km/h, 2 kHz: 2.64 -> 2.27 evaluations a revolution)
FZ_STEP_MAX_CELLS = 0.5
MODEL_TOL = 5e-4  # rms model error tolerated by the misfit test, fraction of the peak-to-peak
NOISE_FLOOR_UE = 0.05  # the misfit test's noise level is at least this (ideal, noise-free data)
FEW_PATCH_SAMPLES = 4.5  # below this many samples across the patch (2 phi_r / dtheta) ...
FEW_TERMS = 3  # ... the tangential stress gets this many Legendre terms (docs/estimator.md)
MODEL_REL_FLOOR = 1e-4  # the fit's own resolution, fraction of Fz: 1e-4 + MODEL_REL_FEW * ...
MODEL_REL_FEW = 1.0e-3  # ... min(1, (6 / samples across the patch)^2) (model_sd, noise-free runs)
SEARCH_TERMS = 6  # at most this many tau terms in the (phi_r, theta_c) search (more: searched again)
MID_TERMS = 5  # tau terms from FEW_PATCH_SAMPLES across the patch ...
MANY_PATCH_SAMPLES = 12.0  # ... and from this many: FrtmFitter.many_terms (default MANY_TERMS)
MANY_TERMS = 5  # (6 lowers Fz's bias there at no cost but moves the contact length: terms_for)
QUIET_MANY_TERMS = 6  # a quiet channel's forces from MANY_PATCH_SAMPLES: this many, polished from ...
# ... a many_terms search (the contact length from there: FrtmFitter.stages_for)
QUIET_NOISE_UE = 2.0  # a channel this quiet (pooled noise, ue) gets more terms below MANY_PATCH_SAMPLES:
QUIET_MID_TERMS = 6  # ... this many from MANY_PATCH_SAMPLES_QUIET samples across the patch ...
MANY_PATCH_SAMPLES_QUIET = 5.5
QUIET_FEW_TERMS = 4  # ... and this many from FEW_PATCH_SAMPLES_QUIET to FEW_PATCH_SAMPLES
FZ_TERMS = 7  # a quiet channel's Fz from FZ_PATCH_SAMPLES to FZ_PATCH_SAMPLES_MAX across the patch:
FZ_PATCH_SAMPLES = 5.5  # ... a second fit with this many terms from the first one's patch
FZ_PATCH_SAMPLES_MAX = 9.0  # (FrtmFitter.fz_terms_for; Fx and the rest from the first fit)
FEW_PATCH_SAMPLES_QUIET = 3.2
CONTACT_SEARCH_MAX_TERMS = 4  # a fit with at most this many terms searches with CONTACT_TERMS first
CONTACT_TERMS = 1  # few samples across the patch: the search for phi_r, theta_c uses 1 tau term
POLISH_OFFSET_MAX_RAD = 0.01  # a larger polish offset is not used (FrtmFitter._polish_offset; ~0.003 seen)
POLISH_OFFSET_POOL = 16  # polish offsets kept per channel (FrtmFitter._polish_offset) ...
POLISH_OFFSET_MOVE = 0.05  # ... one is used from a first stage within this fraction of its phi_r
WARM_JUMP = 3.0  # a fit whose residual exceeds this times its warm start's (+1 ue) is retried ...
WARM_REJECT_MAX = 2  # ... and, if still poor, no start for the next revolution, this many in a row
NOISE_POOL = 32  # revolutions pooled per channel for the misfit test's noise level
CENTRE_PRIOR_SD_RAD = math.radians(0.5)  # width of the patch-centre prior (FrtmFitter.centre_prior)
CENTRE_PRIOR_MIN = 5  # angle-referenced revolutions of a channel before its centre prior is used
GATHER_BLEND_SAMPLES = 300  # up to this many samples a revolution blends speed nodes per gather
END_BASES = 6  # search stages' ends kept per model and thread for the next fits (_EndBasis: the pair's
# mean, r1 and r2, each with its first stage's and its polish's)
TABLE_DTYPE = np.float32  # the unit-response tables (docs/estimator.md: float32 against float64)


def legendre(x: np.ndarray, n_terms: int) -> np.ndarray:
    """Legendre polynomials ``P_0 .. P_{n_terms-1}`` at ``x``: (n_terms, len(x)) (numpy's legvander)."""
    x = np.asarray(x, float)
    if n_terms < 1:
        return np.empty((0, x.size))
    return np.polynomial.legendre.legvander(x, n_terms - 1).T


def quantise_tire(tire: TireParams) -> TireParams:
    """The tire with ``p0`` rounded to :data:`P0_QUANTUM_PA` (the key of :func:`fit_model`)."""
    p0 = round(tire.p0 / P0_QUANTUM_PA) * P0_QUANTUM_PA
    return tire if p0 == tire.p0 else tire.with_(p0=float(p0))


def damping_rates(tire: TireParams, n_modes: int) -> np.ndarray:
    """``nu_n = C_n / (Omega D_n)`` (s) for ``n = 0 .. n_modes``: mode n's phase is
    ``atan(Omega nu_n)``. Zero for an undamped tire."""
    if tire.cw == 0 and tire.cv == 0:
        return np.zeros(n_modes + 1)
    table = frtm.modal_table(tire, 1.0, n_modes)  # D_n > 0 for a stable ring: tan(n gamma) = C / D
    return np.tan(table.ngamma)


def _patch(phi_r: float, patch_points: int, R: float, n_legendre: int):
    """Midpoints and the unit loads (Qv, Qw) (P, B) of Fz = 1 N and tau = P_j, and Fx per P_j."""
    dphi = 2.0 * phi_r / patch_points
    phi0 = -phi_r + (np.arange(patch_points) + 0.5) * dphi
    c, s = np.cos(phi0), np.sin(phi0)
    q_z = 0.75 / (R * phi_r**3) * (phi_r**2 - phi0**2)  # Eq. 9, Fz = 1 N
    q_z /= R * dphi * np.sum(q_z)  # R sum(q_z dphi) = 1 N exactly
    P = legendre(phi0 / phi_r, n_legendre)
    Qv = np.empty((patch_points, 1 + n_legendre))
    Qw = np.empty_like(Qv)
    Qv[:, 0] = 0.0
    Qw[:, 0] = q_z / c * dphi
    Qv[:, 1:] = (P * c * dphi).T  # Eq. 9/11: q_v = tau cos, q_w = tau sin
    Qw[:, 1:] = (P * s * dphi).T
    return phi0, Qv, Qw, -R * dphi * P.sum(axis=1)


def _fourier_many(table: frtm.ModalTable, phi0, Qv, Qw, model: str):
    """:func:`itire.physics.frtm.strain_fourier` for B load sets at once: (N+1, B) each."""
    a = np.outer(table.n, phi0) + table.ngamma[:, None]
    s, c = np.sin(a), np.cos(a)
    Sv, Cv, Sw, Cw = s @ Qv, c @ Qv, s @ Qw, c @ Qw
    wn = (frtm.strain_weight(table.n, model) * (table.tire.y / table.tire.R**2))[:, None]
    A1, A2 = table.A1[:, None], table.A2[:, None]
    return wn * (A1 * Sv - A2 * Cw), wn * (-A1 * Cv - A2 * Sw)


def _grid_many(alpha: np.ndarray, beta: np.ndarray, m: int) -> np.ndarray:
    """Columns of :func:`itire.physics.frtm.grid_from_fourier`: (m, B)."""
    X = np.zeros((m // 2 + 1, alpha.shape[1]), dtype=complex)
    X[: len(alpha)] = (alpha - 1j * beta) * (m / 2.0)
    X[0] = alpha[0] * m
    return np.fft.irfft(X, m, axis=0)


def speed_step(
    tire: TireParams, strain_model: str, n_modes: int, phi_r: float = 0.15, tol: float = SPEED_TOL
) -> tuple[float, float]:
    """Node spacing ``h`` (rad/s) of the speed interpolation and its error bound.

    Returns ``(h, bound_per_h2)``: the interpolation error of the unit-Fz strain (microstrain
    per N) is at most ``bound_per_h2 * h^2`` (module docstring); ``h`` makes that ``tol`` times
    the peak unit strain at ``phi_r``. ``h = inf`` for an undamped tire.
    """
    nu = damping_rates(tire, n_modes)
    table0 = frtm.modal_table(tire, 0.0, n_modes)
    phi0, Qv, Qw, _ = _patch(phi_r, 100, tire.R, 0)
    alpha, beta = _fourier_many(table0, phi0, Qv, Qw, strain_model)
    amp = np.hypot(alpha[:, 0], beta[:, 0]) * 1e6
    bound_per_h2 = 0.25 * float(np.sum(nu**2 * amp))
    if bound_per_h2 == 0:
        return math.inf, 0.0
    peak = float(np.max(np.abs(_grid_many(alpha, beta, 4096))) * 1e6)
    return math.sqrt(tol * peak / bound_per_h2), bound_per_h2


class FitModel:
    """Precomputed unit strain responses over a ``phi_r`` grid, per speed node.

    Attributes
    ----------
    tire, strain_model, n_modes : the FRTM the responses belong to.
    phi_r_grid : (G,) uniform patch half-angles, rad.
    omega_step : spacing ``h`` of the speed nodes ``Omega_k = k h``, rad/s (inf: undamped,
        one node).
    interp_bound_per_h2 : the unit-Fz interpolation error bound is this times ``h^2``,
        microstrain per N (:func:`speed_step`).
    fx_per_coef : (G, n_legendre) ``-R sum(P_j dphi)``: Fx (N) per unit coefficient.
    patch_points, m, n_legendre : patch midpoints, periodic grid size, tau terms.

    :meth:`node` gives node k's (G, B, m + 2) table: strain (microstrain) on the periodic
    grid ``phi_j = 2 pi j / m`` (plus two wrap rows) of each unit load, B = 1 + n_legendre
    (Fz = 1 N, then tau = P_j(phi/phi_r) N/m). Nodes are built on first use (~0.3 s each).
    """

    def __init__(
        self,
        tire: TireParams,
        strain_model: str = "bending",
        n_modes: int | None = None,
        phi_r_min: float = 0.02,
        phi_r_max: float = 0.5,
        phi_r_step: float = 0.004,
        m: int = 4096,
        patch_points: int = 100,
        n_legendre: int = N_LEGENDRE,
    ) -> None:
        self.tire = tire
        self.strain_model = strain_model
        self.n_modes = frtm.DEFAULT_MODES[strain_model] if n_modes is None else n_modes
        grid = np.arange(phi_r_min - phi_r_step, phi_r_max + 2.5 * phi_r_step, phi_r_step)
        self.phi_r_grid = grid[grid > 1e-3]
        self.m = m
        self.patch_points = patch_points
        self.n_legendre = n_legendre
        self.omega_step, self.interp_bound_per_h2 = speed_step(tire, strain_model, self.n_modes)
        self._nodes: OrderedDict[int, np.ndarray] = OrderedDict()
        self._local = threading.local()
        self._patches = [_patch(p, patch_points, tire.R, n_legendre) for p in self.phi_r_grid]
        self.fx_per_coef = np.array([pt[3] for pt in self._patches])

    def node_omega(self, k: int) -> float:
        return 0.0 if k == 0 else k * self.omega_step

    def node(self, k: int) -> np.ndarray:
        """Node k's wrapped table (G, B, m + 2), built on first use (angle last: the search
        gathers and blends along long contiguous rows)."""
        tab = self._nodes.get(k)
        if tab is not None:
            self._nodes.move_to_end(k)
            return tab
        table = frtm.modal_table(self.tire, self.node_omega(k), self.n_modes)
        m = self.m
        tab = np.empty((len(self.phi_r_grid), 1 + self.n_legendre, m + 2), TABLE_DTYPE)
        for gi, (phi0, Qv, Qw, _) in enumerate(self._patches):
            alpha, beta = _fourier_many(table, phi0, Qv, Qw, self.strain_model)
            tab[gi, :, :m] = (_grid_many(alpha, beta, m) * 1e6).T
        tab[:, :, m:] = tab[:, :, :2]
        self._nodes[k] = tab
        while len(self._nodes) > MAX_NODES:
            self._nodes.popitem(last=False)
        return tab

    def blender(self) -> _Blender:
        """This thread's :class:`_Blender` (created on first use)."""
        b = getattr(self._local, "blender", None)
        if b is None:
            b = _Blender((len(self.phi_r_grid), 1 + self.n_legendre, self.m + 2))
            self._local.blender = b
        return b

    @property
    def tables(self) -> np.ndarray:
        """The Omega = 0 tables (G, B, m)."""
        return self.node(0)[:, :, : self.m]

    def speed(self, omega_rad_s: float) -> tuple[np.ndarray, np.ndarray | None, float]:
        """The node tables and weight for ``omega``: ``(lower, upper or None, fraction)``."""
        w = abs(float(omega_rad_s)) if math.isfinite(omega_rad_s) else 0.0
        if not math.isfinite(self.omega_step) or w == 0.0:
            return self.node(0), None, 0.0
        u = w / self.omega_step
        k = int(math.floor(u))
        a = u - k
        if a < 1e-9:
            return self.node(k), None, 0.0
        return self.node(k), self.node(k + 1), a

    def basis(self, phi_r: float, theta: np.ndarray, derivatives: bool = False, omega: float = 0.0):
        """Unit responses at sample angles ``theta`` (rad from the patch centre) at speed ``omega``.

        Returns (n, B) microstrain per unit load; with ``derivatives`` also their
        derivatives with respect to ``phi_r`` and to ``theta`` (both (n, B), per rad).
        Cubic (Catmull-Rom) in ``phi_r``, linear in angle and in Omega.
        """
        return _basis(self, self.speed(omega), phi_r, theta, derivatives)

    def fx_coefficients(self, phi_r: float) -> np.ndarray:
        g, w = _catmull_rom(self.phi_r_grid, phi_r)
        return w[0] @ self.fx_per_coef[g : g + 4]

    def fx_coefficients_derivative(self, phi_r: float) -> np.ndarray:
        g, w = _catmull_rom(self.phi_r_grid, phi_r)
        return w[1] @ self.fx_per_coef[g : g + 4]


def _gather_rows(
    lower: np.ndarray,
    upper: np.ndarray | None,
    a: float,
    g: int,
    i0: np.ndarray,
    nb: int | None = None,
    b0: int = 0,
) -> np.ndarray:
    """The four Catmull-Rom rows ``g .. g+3`` of the tables at the angle cells ``i0`` and ``i0 + 1``,
    (4, B, 2n), blended between two speed nodes (``lower + a (upper - lower)``, as :class:`_Blender`)
    when ``upper`` is given: the one gather of :func:`_basis` and the search's ``evaluate``.

    ``nb``: only the leading ``nb`` unit loads (B = nb), gathered row by row from the tables'
    contiguous ``(nb, m + 2)`` blocks into one contiguous result (``take`` on a view sliced
    along B copies the whole view first, and slicing the gathered rows leaves a strided array
    that the caller's reshape copies again: ~5 % of a 10 km/h fit). ``b0``: from unit load ``b0``
    on (B = nb - b0; the 7-term Fz fit's added column)."""
    idx = np.concatenate([i0, i0 + 1])
    rows = _take_rows(lower, g, idx, nb, b0)
    if upper is not None:
        lo = rows
        rows = _take_rows(upper, g, idx, nb, b0)
        rows -= lo
        rows *= a
        rows += lo
    return rows


def _take_rows(table: np.ndarray, g: int, idx: np.ndarray, nb: int | None, b0: int = 0) -> np.ndarray:
    """``table[g : g + 4, b0:nb, idx]`` as a contiguous (4, nb - b0, len(idx)) array (exact copies)."""
    if b0 == 0 and (nb is None or nb >= table.shape[1]):
        return table[g : g + 4].take(idx, axis=2)
    nb = table.shape[1] if nb is None else nb
    out = np.empty((4, nb - b0, len(idx)), table.dtype)
    for i in range(4):
        table[g + i, b0:nb].take(idx, axis=1, out=out[i], mode="clip")  # in range: clip is exact
    return out


def _basis(model: FitModel, spd, phi_r: float, theta: np.ndarray, derivatives: bool):
    """:meth:`FitModel.basis` (the same arithmetic as the search's, so that a regeneration
    reproduces a fit's residual to rounding)."""
    lower, upper, a = spd
    g, w = _catmull_rom(model.phi_r_grid, phi_r)
    m = model.m
    x = theta * (m / TWO_PI)
    x %= m  # [0, m]: m itself only by rounding, which the two wrap rows cover
    i0 = x.astype(np.intp)
    f = x - i0
    n = len(i0)
    rows = _gather_rows(lower, upper, a, g, i0)
    nb = rows.shape[1]
    rows = rows.reshape(4, -1)
    a2 = (w[0].astype(rows.dtype) @ rows).reshape(nb, 2, n)
    da = a2[:, 1] - a2[:, 0]
    f = f.astype(rows.dtype)
    out = da * f
    out += a2[:, 0]
    out = out.astype(np.float64)
    if not derivatives:
        return out.T
    d2 = (w[1].astype(rows.dtype) @ rows).reshape(nb, 2, n)
    dd = d2[:, 1] - d2[:, 0]
    dphi = dd * f
    dphi += d2[:, 0]
    dth = da * rows.dtype.type(m / TWO_PI)
    return out.T, dphi.T.astype(np.float64), dth.T.astype(np.float64)


def _catmull_rom(grid: np.ndarray, x: float, dtype=np.float64) -> tuple[int, np.ndarray]:
    """First index and (3, 4) weights of the Catmull-Rom cubic at ``x`` (clamped): row 0 the
    weights, rows 1 and 2 their first and second derivatives with respect to ``x``; in ``dtype``
    (the search asks for the tables' precision: the same values, rounded once)."""
    g0 = float(grid[0])
    h = float(grid[1]) - g0
    u = (x - g0) / h
    i = int(math.floor(u))
    i = min(max(i, 1), len(grid) - 3)
    t = min(max(u - i, 0.0), 1.0)
    t2 = t * t
    t3 = t2 * t
    h2 = h * h
    # one flat list: numpy builds it faster than nested ones
    return i - 1, np.array(
        [
            -0.5 * t3 + t2 - 0.5 * t, 1.5 * t3 - 2.5 * t2 + 1.0, -1.5 * t3 + 2.0 * t2 + 0.5 * t,
            0.5 * t3 - 0.5 * t2,
            (-1.5 * t2 + 2.0 * t - 0.5) / h, (4.5 * t2 - 5.0 * t) / h, (-4.5 * t2 + 4.0 * t + 0.5) / h,
            (1.5 * t2 - t) / h,
            (2.0 - 3.0 * t) / h2, (9.0 * t - 5.0) / h2, (4.0 - 9.0 * t) / h2, (3.0 * t - 1.0) / h2,
        ],
        dtype,
    ).reshape(3, 4)  # fmt: skip


class _Blender:
    """The Omega-interpolated table of one revolution, blended row by row as the search touches
    ``phi_r`` cells (a few rows per revolution instead of two gathers per evaluation). One per
    model and thread; the scratch table is reused from revolution to revolution, and so are the
    rows' differences ``upper - lower`` while the revolutions stay between the same two speed nodes
    (39.5 rad/s apart on the damped Table 2 tire: ~33 km/h): a row then costs two passes over its
    cells instead of three, with the same arithmetic (``lower + a (upper - lower)`` in float32).
    Only the rows touched take memory (the two scratch tables are allocated, not written, up
    front)."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        self.table = np.empty(shape, TABLE_DTYPE)
        self.diff = np.empty(shape, TABLE_DTYPE)
        self.stamp = [0] * shape[0]
        self.cols = [0] * shape[0]  # unit loads blended in the row this revolution
        self.dstamp = [0] * shape[0]
        self.dcols = [0] * shape[0]  # unit loads of the row's difference for this pair of nodes
        self.token = 0
        self.pair = 0  # the pair of nodes' token: changes with either node
        self.lower = self.upper = self.table
        self.a = 0.0

    def begin(self, lower: np.ndarray, upper: np.ndarray, a: float) -> None:
        self.token += 1
        if lower is not self.lower or upper is not self.upper:  # held here: a rebuilt node is a new array
            self.pair += 1
        self.lower, self.upper, self.a = lower, upper, a

    def ensure(self, g0: int, nb: int | None = None) -> None:
        """Rows ``g0 .. g0+3`` blended for this revolution, their leading ``nb`` unit loads (all
        when None: a 5-term fit on a 6-term model blends 6 of 7)."""
        nb = self.table.shape[1] if nb is None else nb
        for g in range(g0, g0 + 4):
            done = self.cols[g] if self.stamp[g] == self.token else 0
            if done < nb:
                dd = self.dcols[g] if self.dstamp[g] == self.pair else 0
                if dd < nb:
                    np.subtract(self.upper[g, dd:nb], self.lower[g, dd:nb], out=self.diff[g, dd:nb])
                    self.dstamp[g], self.dcols[g] = self.pair, nb
                row = self.table[g, done:nb]
                np.multiply(self.diff[g, done:nb], self.a, out=row)
                row += self.lower[g, done:nb]
                self.stamp[g], self.cols[g] = self.token, nb


def _cell(grid: np.ndarray, x: float) -> int:
    """First of the four ``phi_r`` grid rows :func:`_catmull_rom` uses at ``x``."""
    i = int(math.floor((x - float(grid[0])) / (float(grid[1]) - float(grid[0]))))
    return min(max(i, 1), len(grid) - 3) - 1


def build_fit_model(
    tire: TireParams, strain_model: str = "bending", n_modes: int | None = None, **kwargs
) -> FitModel:
    """A :class:`FitModel` with its Omega = 0 node built (~0.3 s for 400 modes)."""
    model = FitModel(tire, strain_model, n_modes, **kwargs)
    model.node(0)
    return model


@lru_cache(maxsize=6)
def _cached_model(tire: TireParams, strain_model: str, n_modes: int | None, n_legendre: int) -> FitModel:
    return build_fit_model(tire, strain_model, n_modes, n_legendre=n_legendre)


def fit_model(
    tire: TireParams, strain_model: str = "bending", n_modes: int | None = None, n_legendre: int = N_LEGENDRE
) -> FitModel:
    """Cached :func:`build_fit_model` (default resolution) for the tire with ``p0`` rounded to
    :data:`P0_QUANTUM_PA`: each pressure band has its own model; ``model.tire.p0`` is the
    pressure the fit uses."""
    return _cached_model(quantise_tire(tire), strain_model, n_modes, n_legendre)


@dataclass(frozen=True, slots=True)
class FitResult:
    """One revolution's fit.

    Attributes
    ----------
    fz_n, fx_n : road force on the tire, N (Fz > 0 load, Fx > 0 traction).
    phi_r : patch half-angle, rad.
    theta_c : patch-centre angle in the revolution's ``theta`` frame, rad, in [-pi, pi).
    tau_coef : (n_legendre,) Legendre coefficients of tau, N/m.
    offset_ue : fitted DC strain offset, microstrain.
    residual_ue : rms residual, microstrain.
    signal_ue : rms of the mean-removed signal, microstrain.
    converged : the search met its tolerance (or its first-order test) inside the bounds.
    n_eval : residual evaluations used.
    omega_rad_s : the angular speed the model was evaluated at, rad/s.
    fz_sd_n, fx_sd_n : 1-sigma uncertainties from ``s^2 (J^T J)^-1``, N (``s^2 = RSS/(n-p)``).
    phi_r_sd : 1-sigma uncertainty of ``phi_r``, rad.
    theta_c_sd : 1-sigma uncertainty of ``theta_c``, rad (same covariance).
    noise_ue : noise level of this revolution's residual away from the patch, microstrain rms.
    noise_dof : number of second differences behind ``noise_ue``.
    dof : ``n - p`` (samples minus fitted parameters).
    rss : residual sum of squares, microstrain^2.
    contact_phi_r : the patch half-angle the contact length is read from: ``phi_r`` of the
        search with ``search_terms`` (identifiable) when given, else ``phi_r``.
    contact_theta_c : ``theta_c`` at the end of that search (else ``theta_c``): with
        ``contact_phi_r`` the warm start of the next revolution's first search stage.
    fz_polished_n, fz_polished_sd_n : Fz (N) and its 1-sigma from a second fit with more tau
        terms started at this fit's patch (:meth:`FrtmFitter.fz_terms_for`), NaN without one;
        everything else (the tau coefficients, the residual, Fx) is this fit's.
    stage_evals : the evaluations of ``n_eval`` by stage: the first search (with the cold start or
        the warm start's ``sqrt(Fz)`` rescale), the polish of a two-stage search, the Fz fit
        (``bench/bench_estimator.py --stages``).
    """

    fz_n: float
    fx_n: float
    phi_r: float
    theta_c: float
    tau_coef: np.ndarray
    offset_ue: float
    residual_ue: float
    signal_ue: float
    converged: bool
    n_eval: int
    omega_rad_s: float = 0.0
    fz_sd_n: float = math.nan
    fx_sd_n: float = math.nan
    phi_r_sd: float = math.nan
    theta_c_sd: float = math.nan
    noise_ue: float = math.nan
    noise_dof: int = 0
    dof: int = 0
    rss: float = math.nan
    contact_phi_r: float = math.nan
    contact_theta_c: float = math.nan
    fz_polished_n: float = math.nan
    fz_polished_sd_n: float = math.nan
    stage_evals: tuple[int, int, int] = (0, 0, 0)

    @property
    def fz_reported_n(self) -> float:
        """The Fz an estimate reports, N: ``fz_polished_n`` when there is one, else ``fz_n``."""
        return self.fz_n if math.isnan(self.fz_polished_n) else self.fz_polished_n

    @property
    def fz_reported_sd_n(self) -> float:
        """The 1-sigma of :attr:`fz_reported_n`, N."""
        return self.fz_sd_n if math.isnan(self.fz_polished_n) else self.fz_polished_sd_n

    @property
    def misfit(self) -> float:
        """Reduced chi-square against this revolution's own noise level."""
        return self.rss / max(self.dof, 1) / self.noise_ue**2 if self.noise_ue > 0 else math.nan


def _solve(
    At: np.ndarray, y: np.ndarray, scale: list | None = None, M: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, tuple]:
    """Linear least squares ``A c = y`` by column-scaled normal equations, from ``A^T``
    ((k, n), k small: the columns as contiguous rows).

    Returns the solution, ``A.T @ A`` and its scaled Cholesky factor (for
    :func:`_factor_solve`; LAPACK's posv/potrs directly: the search makes one such solve per
    evaluation, where ``np.linalg.solve``'s call overhead was a fifth of the fit). ``scale``: a
    list the column scaling ``s = diag(A^T A)^-1/2`` (and ``s s^T``) is kept in after its first
    use, for the next solves of the same columns (a search: any nearby scaling conditions as well,
    and the solution does not depend on it). ``M``: ``A.T @ A`` when known (the same columns'
    product from an earlier evaluation)."""
    M = At @ At.T if M is None else M
    if scale:
        s, ss = scale
    else:
        s = 1.0 / np.sqrt(M.diagonal() + 1e-300)
        ss = s[:, None] * s  # np.outer's own product, without its call
        if scale is not None:
            scale[:] = (s, ss)
    Ms = M * ss
    c, x, info = _posv(Ms, (At @ y) * s, lower=1)
    if info == 0:
        return x * s, M, (c, s)
    fac = _factor(Ms, s)
    return _factor_solve(fac, At @ y), M, fac


def _factor(Ms: np.ndarray, s: np.ndarray) -> tuple:
    c, info = _potrf(Ms, lower=1)
    if info != 0:  # not positive definite (collinear columns): a ridge of 1e-12 of the unit diagonal
        c, info = _potrf(Ms + 1e-12 * np.eye(len(Ms)), lower=1)
        if info != 0:
            raise np.linalg.LinAlgError("singular normal equations")
    return c, s


def _factor_solve(fac: tuple, b: np.ndarray) -> np.ndarray:
    """``M^-1 b`` from :func:`_factor`'s ``(L, s)`` (``s M s = L L^T``); b (k,) or (k, q)."""
    c, s = fac
    sb = s if b.ndim == 1 else s[:, None]
    x, info = _potrs(c, b * sb, lower=1)
    return x * sb


def _solve2(H: tuple, ridge: float, g0: float, g1: float, lam: float = 0.0) -> tuple[float, float]:
    """``(H + lam diag(H) + ridge I)^-1 g`` for a symmetric 2 x 2 ``H = (h00, h01, h11)`` in closed
    form, in Python floats ((inf, inf) when not positive definite)."""
    h00, h01, h11 = H
    a, d = h00 + lam * h00 + ridge, h11 + lam * h11 + ridge
    det = a * d - h01 * h01
    if not det > 0.0:
        return math.inf, math.inf
    return (d * g0 - h01 * g1) / det, (a * g1 - h01 * g0) / det


def _wrap(a: float) -> float:
    return (a + math.pi) % TWO_PI - math.pi


def residual_noise(theta: np.ndarray, r: np.ndarray, theta_c: float, phi_r: float) -> tuple[float, int]:
    """Noise level (microstrain rms) from the residual ``r`` away from the patch.

    Second differences ``r[i+1] - 2 r[i] + r[i-1]`` of consecutive samples farther than
    ``phi_r + NOISE_MARGIN_RAD`` from the patch centre: their mean square is ``6 sigma^2``
    for white noise, while a smooth model error is suppressed by ``(n dtheta)^2``. Returns
    ``(sigma, count)``; all samples are used when fewer than 4 triples lie outside.
    """
    w = phi_r + NOISE_MARGIN_RAD
    n = len(r)
    d2 = r[2:] - 2.0 * r[1:-1] + r[:-2]  # every consecutive triple's second difference
    if n > 8 and theta[0] <= theta_c - w and theta_c + w <= theta[-1] and theta[-1] > theta[0]:
        # the usual window (increasing theta, the patch inside): two contiguous far ranges, whose
        # second differences are slices of the whole residual's
        i_a, i_b = theta.searchsorted([theta_c - w, theta_c + w]).tolist()
        parts = [p for p in (d2[: max(i_a - 2, 0)], d2[i_b:]) if len(p)]
        count = sum(len(p) for p in parts)
        if count >= 4:
            return math.sqrt(sum(float(p @ p) for p in parts) / (6.0 * count)), count
    else:
        far = np.abs((theta - theta_c + math.pi) % TWO_PI - math.pi) > w
        ok = far[2:] & far[1:-1] & far[:-2]
        if np.count_nonzero(ok) >= 4:
            far_d2 = d2[ok]
            return math.sqrt(float(far_d2 @ far_d2) / (6.0 * len(far_d2))), len(far_d2)
    if len(d2) == 0:  # too few far samples: all of them (none: no noise level)
        return math.nan, 0
    return math.sqrt(float(d2 @ d2) / (6.0 * len(d2))), len(d2)


@dataclass(frozen=True, slots=True)
class CentrePrior:
    """A Gaussian prior on a revolution's patch-centre angle ``theta_c``.

    Attributes
    ----------
    centre_rad : the prior's centre, rad (in the revolution's ``theta`` frame).
    sd_rad : its standard deviation, rad.
    noise_ue : the strain noise (microstrain rms) that weighs it against the residual: the
        search minimises ``RSS + noise_ue^2 ((theta_c - centre_rad) / sd_rad)^2``.
    """

    centre_rad: float
    sd_rad: float
    noise_ue: float

    @property
    def weight(self) -> float:
        """``noise_ue^2 / sd_rad^2``, microstrain^2 per rad^2."""
        return self.noise_ue**2 / self.sd_rad**2


@dataclass(frozen=True, slots=True, eq=False)
class _EndBasis:
    """Where a fit's search stage ended and the basis there, kept per model and thread
    (``FitModel._local``, the last :data:`END_BASES`) for the next :func:`fit_revolution`: what an
    evaluation at that point computes before the strain enters (the gathered rows, ``A^T`` with its
    DC row, ``A^T A``) and its derivatives. The live pair fits its rosettes' strain on the samples
    of their mean's fit, starting where that fit's first stage ended
    (:meth:`FrtmFitter.warm_from`): their first evaluation is at this point, on the same samples
    and speed, and only the strain differs. Reused only at the same speed, the same sample angles
    (``np.array_equal`` with a copy of the fit's), the same point (``==``) and the same unit loads:
    the numbers the evaluation would compute."""

    omega: float
    n: int
    theta: np.ndarray
    phi_r: float
    theta_c: float
    cnb: int
    At: np.ndarray
    AtA: np.ndarray
    rows: tuple
    D: np.ndarray | None


def fit_revolution(
    model: FitModel,
    theta: np.ndarray,
    strain_ue: np.ndarray,
    start: tuple[float, float] | None = None,
    omega_rad_s: float = 0.0,
    max_iter: int = 40,
    theta_c_bound: float | None = None,
    rtol: float = 1e-6,
    xtol: float = 5e-6,
    n_terms: int | None = None,
    centres: tuple[float, ...] | None = None,
    search_terms: int | None = None,
    start_fz_n: float | None = None,
    centre_prior: CentrePrior | None = None,
    polish_offset: tuple[tuple[float, float, float], ...] | None = None,
    fz_terms: int | None = None,
) -> FitResult:
    """Variable-projection fit of one revolution.

    The search is Levenberg-Marquardt on ``(phi_r, theta_c)`` with the Kaufman Jacobian of
    the projected residual ``-(I - A A+) (dA/dp) c`` (``dA/dp`` from the tables' Catmull-Rom
    and angle-slope derivatives: no finite differences).

    Parameters
    ----------
    model : the precomputed responses.
    theta : (n,) sample angles from the (nominal) patch centre, rad.
    strain_ue : (n,) measured strain, microstrain.
    start : warm start ``(phi_r, theta_c)``; None searches ``theta_c`` over the whole
        revolution and ``phi_r`` over its grid first (cold start).
    omega_rad_s : the revolution's angular speed (``2 pi / dt_turn``), rad/s: selects the
        damped model (irrelevant for an undamped tire).
    max_iter : Levenberg-Marquardt iterations.
    theta_c_bound : ``|theta_c|`` limit, rad (None: free, wrapped to [-pi, pi)); a search
        ending on the bound is not converged.
    n_terms : tangential-stress terms (a leading subset of the model's; default all).
    centres : restart: search ``phi_r`` at these patch centres and the strain maximum only
        (instead of the whole-revolution grid of the cold start).
    search_terms : the nonlinear search on ``(phi_r, theta_c)`` uses only this many tau terms
        (where ``phi_r`` is identifiable), then the linear unknowns, the residual and the
        uncertainty come from all ``n_terms`` at that point.
    start_fz_n : Fz (N) of the revolution the warm start comes from: when the Fz fitted at
        ``start`` differs from it by more than 5 %, ``phi_r`` is first rescaled by the square
        root of the ratio (the patch law) if that lowers the cost.
    polish_offset : candidates ``(contact_phi_r, dphi_r, dtheta_c)``, rad: a two-stage search
        (``search_terms``) starts its polish at the first stage's end plus the ``(dphi_r,
        dtheta_c)`` of the candidate whose ``contact_phi_r`` is nearest that end's ``phi_r``, within
        :data:`POLISH_OFFSET_MOVE` of it (the newest on a tie; :meth:`FrtmFitter.fit` passes where
        the channel's recent polishes ended from their first stages); none there or None: at the
        first stage's end.
    fz_terms : more tau terms than ``n_terms`` (at most the model's): after the fit, a further
        search with this many from its end gives ``FitResult.fz_polished_n`` and its sd (when it
        converges; everything else stays this fit's, :meth:`FrtmFitter.fz_terms_for`). Its first
        evaluation is the fit's last one with the added columns: only those are gathered.
    centre_prior : a Gaussian prior on ``theta_c`` (:class:`CentrePrior`): the search minimises
        ``RSS + noise^2 ((theta_c - centre) / sd)^2`` (the maximum a posteriori estimate for
        white noise of that level) and the uncertainties include the prior's information;
        ``rss``, ``residual_ue`` and the misfit stay those of the data alone.
    rtol, xtol : converged when an accepted step lowers the cost by less than ``rtol``
        (relative) or moves both unknowns by less than ``xtol`` rad; a step that cannot be
        improved counts as converged only when the Gauss-Newton prediction of the remaining
        decrease is at most :data:`STALL_FRACTION` times the residual variance (the step left
        is within one standard error) or the step is below the tables' resolution (a quarter
        of the ``phi_r`` step, half an angle cell); else the search stalled: not converged.

    Raises
    ------
    EstimationError : fewer samples than fitted parameters + 2.
    """
    theta = np.asarray(theta, float)
    y = np.asarray(strain_ue, float)
    n = len(y)
    nl = model.n_legendre if n_terms is None else max(1, min(int(n_terms), model.n_legendre))
    nb = 1 + nl
    n_par = nb + 3
    if n < n_par + 2:
        raise EstimationError(f"{n} samples: FRTM-fit needs > {n_par + 1} (it fits {n_par} parameters)")
    lo, hi = float(model.phi_r_grid[1]), float(model.phi_r_grid[-3])
    # a Gauss-Newton step below the tables' resolution (a quarter phi_r cell, half an angle cell)
    resolution = (0.25 * float(model.phi_r_grid[1] - model.phi_r_grid[0]), 0.5 * TWO_PI / model.m)
    lower, upper, a_w = model.speed(omega_rad_s)
    blender = None
    if upper is not None and n > GATHER_BLEND_SAMPLES:
        # between two speed nodes, many samples: blend the whole rows the search touches
        blender = model.blender()
        blender.begin(lower, upper, a_w)
        lower, upper = blender.table, None
    # few samples: blend the gathered samples of both nodes at each evaluation (cheaper than
    # whole rows of m angles; the same arithmetic, lower + a (upper - lower))
    # the search gathers the leading snb (then nb) unit loads of the whole tables (_gather_rows)
    snb = nb if search_terms is None else 1 + max(1, min(int(search_terms), nl))
    cur = [snb]  # the leading responses (Fz and tau terms) of the current search stage
    grid = model.phi_r_grid
    m = model.m
    n_eval = 0
    dofs = [max(n - n_par, 1)]  # n - p of the current search stage
    xs = theta * (m / TWO_PI)
    xs %= m
    rows_dtype = lower.dtype
    prior_w = 0.0 if centre_prior is None else centre_prior.weight  # ue^2 / rad^2
    prior_c = 0.0 if centre_prior is None else float(centre_prior.centre_rad)

    m_per_rad = m / TWO_PI
    neg_slope = rows_dtype.type(-m_per_rad)  # d/dtheta_c = -d/dtheta, per rad, in the tables' precision
    res_phi, res_theta = resolution
    nfz = 0 if fz_terms is None else max(0, min(int(fz_terms), model.n_legendre) - nl)  # Fz fit's added terms
    scales = {k: [] for k in (snb, nb, nb + nfz)}  # the column scaling of each search stage's solves (_solve)

    # the last fits' ends in this thread (_EndBasis): a fit of other strain on the same samples (the
    # live pair's rosettes after their mean) that evaluates at such a point reuses its basis
    ends = getattr(model._local, "end_bases", ())
    memos = [e for e in ends if e.omega == float(omega_rad_s) and e.n == n]
    memo_hit = None  # the memo that served an evaluation (derivatives reuse its D)

    def evaluate(p, prev: np.ndarray | None = None) -> list:
        """The projected fit at ``p = (phi_r, theta_c)``: [cost, r, coef, A^T (B + 1, n), A^T A,
        factor, gathered rows, theta_c, the gradient's products (None until :func:`gradient`)]; the
        cost is the RSS plus the centre prior's penalty. ``prev``: the gathered rows of an evaluation
        at the same point with fewer unit loads (the Fz fit's start): only the added ones are gathered."""
        nonlocal n_eval, memo_hit
        n_eval += 1
        phi_r, theta_c = float(p[0]), float(p[1])
        for memo in memos:
            if phi_r == memo.phi_r and theta_c == memo.theta_c and cur[0] == memo.cnb and prev is None:
                if not np.array_equal(memo.theta, theta):
                    memos.remove(memo)  # other samples
                    break
                memo_hit = memo
                At = memo.At
                coef, AtA, fac = _solve(At, y, scales[cur[0]], memo.AtA)
                r = y - coef @ At
                cost = float(r @ r)
                if prior_w:
                    cost += prior_w * _wrap(theta_c - prior_c) ** 2
                return [cost, r, coef, At, AtA, fac, memo.rows, theta_c, None, phi_r]
        if blender is not None:
            blender.ensure(_cell(grid, phi_r), cur[0])
        cnb = cur[0]
        g, w32 = _catmull_rom(grid, phi_r, rows_dtype)
        x = xs - (theta_c * m_per_rad) % m  # (-m, m) ...
        np.add(x, m, out=x, where=x < 0.0)  # ... [0, m]: m itself only by rounding (the two wrap rows)
        i0 = x.astype(np.intp)
        f = (x - i0).astype(rows_dtype)
        if prev is None:
            rows = _gather_rows(lower, upper, a_w, g, i0, cnb).reshape(4, -1)
        else:  # the same cells: the leading unit loads' rows as they were, the added ones gathered
            pb = prev.shape[1] // (2 * n)
            rows = _gather_rows(lower, upper, a_w, g, i0, cnb, pb)
            rows = np.concatenate([prev.reshape(4, pb, 2 * n), rows], axis=1).reshape(4, -1)
        a2 = (w32[0] @ rows).reshape(cnb, 2, n)
        da = a2[:, 1] - a2[:, 0]
        At = np.empty((cnb + 1, n))
        t = da * f  # in the tables' precision (no mixed-type loops) ...
        t += a2[:, 0]
        At[:cnb] = t  # ... float64 from here
        At[cnb] = 1.0  # the DC offset
        coef, AtA, fac = _solve(At, y, scales[cnb])
        r = y - coef @ At
        cost = float(r @ r)
        if prior_w:
            cost += prior_w * _wrap(theta_c - prior_c) ** 2
        return [cost, r, coef, At, AtA, fac, (w32, rows, da, f, cnb), theta_c, None, phi_r]

    def derivatives(pt: list) -> np.ndarray:
        """(4, B, n): d(basis)/d(phi_r), d(basis)/d(theta_c), d2(basis)/d(phi_r)^2 and
        d2(basis)/d(phi_r)d(theta_c) at an evaluated point, from its gathered rows (per rad,
        rad^2; ``d/dtheta_c = -d/dtheta``: the basis is sampled at ``theta - theta_c``)."""
        if memo_hit is not None and pt[6] is memo_hit.rows and memo_hit.D is not None:
            return memo_hit.D
        w32, rows, da, f, cnb = pt[6]
        d2 = (w32[1:] @ rows).reshape(2, cnb, 2, n)  # (order, B, cell side, n)
        dd = d2[:, :, 1] - d2[:, :, 0]
        D = np.empty((4, cnb, n), rows.dtype)  # in the tables' precision, float64 at the end
        np.multiply(dd, f, out=D[0::2])
        D[0::2] += d2[:, :, 0]
        np.multiply(da, neg_slope, out=D[1])
        np.multiply(dd[0], neg_slope, out=D[3])
        return D.astype(np.float64)

    def clip(p) -> tuple[float, float]:
        phi_r = min(max(float(p[0]), lo), hi)
        if theta_c_bound is None:
            return phi_r, _wrap(float(p[1]))
        return phi_r, min(max(float(p[1]), -theta_c_bound), theta_c_bound)

    if start is None or centres is not None:
        p = clip(_cold_start(lambda q: evaluate(q)[0], theta, y, lo, hi, theta_c_bound, centres))
    else:
        p = clip(start)

    def gradient(pt: list, D: np.ndarray) -> tuple[tuple, tuple, tuple]:
        """``g = J^T r``, ``H = J^T J`` and the exact Hessian ``Hn`` of ``cost / 2`` on ``(phi_r,
        theta_c)`` (``g`` as two floats, ``H`` and ``Hn`` as ``(h00, h01, h11)``), from blocks of
        length-n products only (``J`` is never formed); also kept in ``pt[8]`` with the products
        the uncertainty needs.

        Golub-Pereyra: ``J = -(A dc + V)`` with ``V_k = dA_k c`` and ``dc_k = (A^T A)^-1 (R_k -
        A^T V_k)`` the coefficients' derivatives, ``R_k = dA_k^T r``; ``A^T r = 0``, so ``g = -V^T r``.
        Since ``A^T A dc = R - A^T V``: ``J^T J = dc^T R + (A^T V)^T dc + V^T V``. Exact:
        ``(A^T V)^T dc + V^T V - r^T d2A_pq c - R^T dc``, ``d2A/dtheta_c^2 = 0`` (linear in angle).
        The second-order term matters: in phi_r the noise times the model's curvature was ~30
        times J^T J on a 1 ue revolution at 10 km/h (Gauss-Newton overshot). The 2 x 2 algebra
        is in Python floats (numpy's call costs more than the arithmetic)."""
        r, coef, At, fac = pt[1], pt[2], pt[3], pt[5]
        cb = coef[:-1]
        cnb = len(cb)
        rD = (D.reshape(4 * cnb, n) @ r).reshape(4, cnb)  # dA^T r for the four derivatives
        V = cb @ D[:2]  # (2, n)
        AtV = At @ V.T  # (B + 1, 2)
        rhs = np.zeros((cnb + 1, 4))
        rhs[:, :2] = AtV
        rhs[:cnb, 2:] = rD[:2].T  # R (the DC column's derivative is 0)
        G = _factor_solve(fac, rhs)
        dc = G[:, 2:] - G[:, :2]  # d(coef)/dp
        (x00, x01), (x10, x11), (y00, y01), (y10, y11) = (rhs.T @ dc).tolist()  # (A^T V)^T dc, R^T dc
        (v00, v01), (_, v11) = (V @ V.T).tolist()
        vr0, vr1, s00, s01 = (rD @ cb).tolist()  # V^T r and r^T d2A c (d2A/dphi_r dtheta_c: s01)
        h00 = y00 + x00 + v00
        h01 = 0.5 * (y10 + y01 + x01 + x10) + v01
        h11 = y11 + x11 + v11
        n00 = x00 + v00 - s00 - y00
        n01 = 0.5 * (x01 + x10 - y01 - y10) + v01 - s01
        n11 = x11 + v11 - y11
        g0, g1 = -vr0, -vr1
        if prior_w:  # + prior_w (theta_c - centre)^2 / 2: its gradient and curvature
            g1 += prior_w * _wrap(pt[7] - prior_c)
            h11 += prior_w
            n11 += prior_w
        pt[8] = (G, AtV, v00, v01, v11)
        return (g0, g1), (h00, h01, h11), (n00, n01, n11)

    def lm(
        p: tuple,
        max_iter: int,
        pt: list | None = None,
        stop: float = STOP_FRACTION,
        newton_stop: float = 0.0,
        step_max: float = 0.0,
        newton_end: float = 0.0,
    ):
        """The damped Newton search from ``p`` (``pt``: its evaluation, if made). Converged when the
        decrease left is <= ``stop`` s^2, or (``newton_stop`` > 0, a first stage that only gives a
        patch) it is <= ``newton_stop`` s^2 with a positive definite Hessian: then the Newton step's
        end is returned unevaluated (``pt`` stays at the point before it). ``step_max`` > 0: a step
        moves ``phi_r`` by at most this (rad; the step shortened along its direction).
        ``newton_end`` > 0: likewise at <= ``newton_end`` s^2 left (and a Newton step within
        ``step_max``), but the step's end is evaluated and, if the cost went down, returned converged
        without its derivatives (``pt`` marked by an 11th item, the evaluation before it; the
        uncertainty from its first derivatives, :func:`schur`)."""
        pt = evaluate(p) if pt is None else pt
        D = derivatives(pt)
        lam = 1e-3
        converged = False
        for _ in range(max_iter):
            cost = pt[0]
            (g0, g1), H, Hn = gradient(pt, D)
            s2 = cost / dofs[0]
            gn0, gn1 = _solve2(H, 1e-12 * (H[0] + H[2] + 1e-30), g0, g1)
            pred = g0 * gn0 + g1 * gn1  # the Gauss-Newton decrease of the cost still to be had
            newton = Hn[0] > 0 and Hn[0] * Hn[2] > Hn[1] ** 2
            # the decrease of the cost still to be had: Newton's where the Hessian is positive
            # definite (the cost's own curvature), else Gauss-Newton's
            if newton:
                u0, u1 = _solve2(Hn, 0.0, g0, g1)
                left = g0 * u0 + g1 * u1
            else:
                left = pred
            if left <= stop * s2:
                converged = True
                break
            if newton and left <= newton_stop * s2:
                q0, q1 = p[0] - u0, p[1] - u1
                if lo < q0 < hi and (theta_c_bound is None or abs(q1) < theta_c_bound):  # inside the bounds
                    p = clip((q0, q1))
                    converged = True
                    break
            if newton and left <= newton_end * s2 and (not step_max or abs(u0) <= step_max):
                q0, q1 = p[0] - u0, p[1] - u1
                if lo < q0 < hi and (theta_c_bound is None or abs(q1) < theta_c_bound):
                    q = clip((q0, q1))
                    new = evaluate(q)
                    if new[0] <= cost:
                        new.append(pt)
                        p, pt = q, new
                        converged = True
                        break
            M = Hn if newton else H
            improved = False
            at_minimum = None  # the stall test, made once 10 steps have failed to descend
            tries = 0
            delta = None
            while True:
                tries += 1
                if delta is None:
                    d0, d1 = _solve2(M, 1e-12 * (M[0] + M[2]), g0, g1, lam)
                    if not (math.isfinite(d0) and math.isfinite(d1)):
                        lam *= 10.0
                        if lam > 1e8:
                            break
                        continue
                    delta = (-d0, -d1)
                    if step_max and abs(d0) > step_max:  # the polish's trust region in phi_r
                        k = step_max / abs(d0)
                        delta = (-d0 * k, -d1 * k)
                q = clip((p[0] + delta[0], p[1] + delta[1]))
                new = evaluate(q)
                if new[0] <= cost:
                    rel = (cost - new[0]) / max(cost, 1e-30)
                    small_step = abs(q[0] - p[0]) < xtol and abs(q[1] - p[1]) < xtol
                    p, pt = q, new
                    D = derivatives(pt)
                    lam = max(lam / 4.0, 1e-9)
                    improved = True
                    if rel < rtol or small_step:
                        converged = True
                    break
                # backtrack along the step to the minimum of the parabola through the cost,
                # its slope 2 g.d and the cost found, and damp the next steps by as much
                e0, e1 = q[0] - p[0], q[1] - p[1]
                slope = 2.0 * (g0 * e0 + g1 * e1)
                curv = new[0] - cost - slope
                t = -slope / (2.0 * curv) if slope < 0 and curv > 0 else 0.25
                t = min(max(t, 0.1), 0.5)
                delta = (t * e0, t * e1)
                lam = lam / t
                if lam > 1e8:
                    break
                if tries == 10:
                    # no descent in 10 steps: a minimum if the Gauss-Newton step left is within
                    # the parameters' standard error (g H^-1 g = step^T H step <= s^2) or below
                    # the tables' resolution (where the interpolated cost has its kinks); else
                    # keep shrinking (lambda to 1e8) before calling the search stalled
                    small = abs(gn0) < res_phi and abs(gn1) < res_theta
                    at_minimum = small or pred <= STALL_FRACTION * s2
                    if at_minimum:
                        break
            if not improved:
                converged = bool(at_minimum)
                break
            if converged:
                break
        return p, pt, D, converged

    pt0 = None
    if start_fz_n is not None and start is not None and centres is None and start_fz_n > 0:
        # the load changed since the warm start's revolution: scale phi_r by the patch law's
        # sqrt(Fz) (itire.physics.contact's default exponent) from the Fz fitted at the start
        pt0 = evaluate(p)
        ratio = float(pt0[2][0]) / start_fz_n
        if ratio > 0 and abs(ratio - 1.0) > 0.05:
            q = clip((p[0] * math.sqrt(ratio), p[1]))
            pt1 = evaluate(q)
            if pt1[0] < pt0[0]:
                p, pt0 = q, pt1
    # a two-stage search stops its stages a little earlier (their stops: the constants' comments)
    # a quiet channel's first stage (more than CONTACT_TERMS terms) gives only the patch: it may
    # end on an unevaluated Newton step (SEARCH_NEWTON)
    newton_stop = SEARCH_NEWTON if nb > snb > 1 + CONTACT_TERMS else 0.0
    p, pt, D, converged = lm(p, max_iter, pt0, SEARCH_STOP if snb < nb else STOP_FRACTION, newton_stop)
    contact_phi_r, contact_theta_c = p
    # the stages' ends for the next fits in this thread (_EndBasis; D only when it is the point's
    # own: not after lm's newton_end, whose point was not differentiated)
    theta_kept = theta.copy()
    omega_kept = float(omega_rad_s)
    new_ends = [_EndBasis(omega_kept, n, theta_kept, pt[9], pt[7], pt[6][4], pt[3], pt[4], pt[6], D)]
    e_first = n_eval
    if snb < nb:  # the patch found with few terms (identifiable); all terms polish from there
        cur[0] = nb
        # where a recent polish at this patch (a load seen before) went from its first stage's end
        best, near = None, POLISH_OFFSET_MOVE * p[0]
        for cand in reversed(polish_offset or ()):
            if abs(cand[0] - p[0]) < near:
                best, near = cand, abs(cand[0] - p[0])
        if best is not None:
            p = clip((p[0] + best[1], p[1] + best[2]))
        # a quiet channel's polish: its steps in phi_r capped (POLISH_STEP_MAX_CELLS)
        step_max = POLISH_STEP_MAX_CELLS * float(grid[1] - grid[0]) if newton_stop else 0.0
        # ... ending on its Newton step, evaluated but not tested, once <= QUIET_NEWTON_END s^2 is left
        newton_end = QUIET_NEWTON_END if step_max else 0.0
        p, pt, D, converged = lm(p, max_iter, None, POLISH_STOP, 0.0, step_max, newton_end)
    phi_r, theta_c = p
    e_polish = n_eval - e_first
    if snb < nb:
        D_end = D if len(pt) == 10 else None
        new_ends.append(_EndBasis(omega_kept, n, theta_kept, pt[9], pt[7], nb, pt[3], pt[4], pt[6], D_end))
    model._local.end_bases = (*ends[len(new_ends) - END_BASES :], *new_ends)
    r, coef, fac = pt[1], pt[2], pt[5]
    cost = float(r @ r)  # the data's RSS (without the centre prior's penalty)
    if not (lo < phi_r < hi) or (theta_c_bound is not None and abs(theta_c) >= theta_c_bound):
        converged = False
    tau = coef[1 : 1 + nl]
    g, w = _catmull_rom(grid, phi_r)  # model.fx_coefficients and its derivative
    fxc = (w[0] @ model.fx_per_coef[g : g + 4])[:nl]
    fx = float(fxc @ tau)
    dof = n - n_par
    s2 = cost / dof

    # the covariance s^2 (J^T J)^-1 of the full Jacobian [A, V] over (Fz, tau_j, offset, phi_r,
    # theta_c), by blocks: with G_V = (A^T A)^-1 A^T V (the gradient's solve) the nonlinear block
    # is the inverse of the Schur complement S = V^T V - (A^T V)^T G_V, and a linear combination
    # e (linear part e_c, nonlinear e_p) has e^T (J^T J)^-1 e = e_c^T (A^T A)^-1 e_c + u^T S^-1 u,
    # u = G_V^T e_c - e_p
    def schur(pt: list, D, s2: float):
        """G_V and the Schur complement S of the evaluation ``pt`` (its gradient's products; the
        centre prior's information on theta_c added: 1 / sd^2, in units of s^2). A search's end that
        was not differentiated (lm's ``newton_end``): from its first derivatives alone (``V``)."""
        if pt[8] is None and len(pt) > 10:
            w32, rows, da, f, cnb = pt[6]
            d1 = (w32[1] @ rows).reshape(cnb, 2, n)
            D1 = np.empty((2, cnb, n), rows.dtype)  # derivatives' first two, the same arithmetic
            np.multiply(d1[:, 1] - d1[:, 0], f, out=D1[0])
            D1[0] += d1[:, 0]
            np.multiply(da, neg_slope, out=D1[1])
            V = pt[2][:-1] @ D1.astype(np.float64)
            AtV = pt[3] @ V.T
            (v00, v01), (_, v11) = (V @ V.T).tolist()
            pt[8] = (_factor_solve(pt[5], AtV), AtV, v00, v01, v11)
        elif pt[8] is None:
            gradient(pt, D)
        G, AtV, v00, v01, v11 = pt[8]
        GV = G[:, :2]
        (k00, k01), (_, k11) = (AtV.T @ GV).tolist()
        s00, s01, s11 = v00 - k00, v01 - k01, v11 - k11
        if centre_prior is not None:
            s11 += s2 / centre_prior.sd_rad**2
        return GV, s00, s01, s11

    GV, s00, s01, s11 = schur(pt, D, s2)
    Ec = np.zeros((nb + 1, 2))
    Ec[0, 0] = 1.0  # Fz
    Ec[1 : 1 + nl, 1] = fxc  # Fx = fxc(phi_r) . tau
    Z = _factor_solve(fac, Ec)
    (zfz, _), (_, zfx) = (Ec.T @ Z).tolist()
    (ufz0, ufz1), (ufx0, ufx1) = (Ec.T @ GV).tolist()
    ufx0 -= float((w[1] @ model.fx_per_coef[g : g + 4])[:nl] @ tau)  # - e_p: dFx/dphi_r
    det = s00 * s11 - s01 * s01
    if s00 > 0.0 and det > 0.0:
        i00, i01, i11 = s11 / det, -s01 / det, s00 / det  # S^-1
        var = (
            zfz + i00 * ufz0 * ufz0 + 2.0 * i01 * ufz0 * ufz1 + i11 * ufz1 * ufz1,
            zfx + i00 * ufx0 * ufx0 + 2.0 * i01 * ufx0 * ufx1 + i11 * ufx1 * ufx1,
            i00,
            i11,
        )
        fz_sd, fx_sd, phi_sd, tc_sd = (math.sqrt(max(v * s2, 0.0)) for v in var)
    else:
        fz_sd = fx_sd = phi_sd = tc_sd = math.inf
    noise, noise_dof = residual_noise(theta, r, theta_c, phi_r)
    fz_pol = fz_pol_sd = math.nan
    nb7 = nb + nfz
    if nfz and n >= nb7 + 5:
        # the Fz fit with more terms from this fit's end: its first evaluation is this fit's last one
        # with the added unit loads gathered at the same cells (the same numbers as a new gather)
        cur[0] = nb7
        dofs[0] = max(n - nb7 - 3, 1)
        step7 = FZ_STEP_MAX_CELLS * float(grid[1] - grid[0])  # its steps in phi_r capped
        p7, pt7, D7, conv7 = lm(p, max_iter, evaluate(p, pt[6][1]), STOP_FRACTION, 0.0, step7)
        if not (lo < p7[0] < hi) or (theta_c_bound is not None and abs(p7[1]) >= theta_c_bound):
            conv7 = False
        if conv7:
            r7 = pt7[1]
            s2_7 = float(r7 @ r7) / (n - nb7 - 3)
            GV7, s00, s01, s11 = schur(pt7, D7, s2_7)
            e0 = np.zeros(nb7 + 1)
            e0[0] = 1.0
            zfz = float(_factor_solve(pt7[5], e0)[0])
            u0, u1 = GV7[0].tolist()
            det = s00 * s11 - s01 * s01
            if s00 > 0.0 and det > 0.0:
                var = zfz + (s11 * u0 * u0 - 2.0 * s01 * u0 * u1 + s00 * u1 * u1) / det
                fz_pol, fz_pol_sd = float(pt7[2][0]), math.sqrt(max(var * s2_7, 0.0))
            if not (math.isfinite(fz_pol) and math.isfinite(fz_pol_sd)):
                fz_pol = fz_pol_sd = math.nan
    return FitResult(
        fz_n=float(coef[0]),
        fx_n=fx,
        phi_r=phi_r,
        theta_c=theta_c,
        tau_coef=np.array(tau),
        offset_ue=float(coef[-1]),
        residual_ue=math.sqrt(cost / n),
        signal_ue=math.sqrt(max(float(y @ y) / n - (float(y.sum()) / n) ** 2, 0.0)),
        converged=converged,
        n_eval=n_eval,
        omega_rad_s=float(omega_rad_s),
        fz_sd_n=fz_sd,
        fx_sd_n=fx_sd,
        phi_r_sd=phi_sd,
        theta_c_sd=tc_sd,
        noise_ue=noise,
        noise_dof=noise_dof,
        dof=dof,
        rss=cost,
        contact_phi_r=contact_phi_r if snb < nb else phi_r,
        contact_theta_c=contact_theta_c if snb < nb else theta_c,
        fz_polished_n=fz_pol,
        fz_polished_sd_n=fz_pol_sd,
        stage_evals=(e_first, e_polish, n_eval - e_first - e_polish),
    )


def _cold_start(cost_at, theta, y, lo, hi, theta_c_bound, centres=None) -> np.ndarray:
    """Start of a fit without a previous revolution: the patch centre over the whole revolution
    (16 angles, 0 and the smoothed strain maximum, at a mid-range ``phi_r``), then ``phi_r``
    over 16 values at the best centre (and at the second best when its cost is within 1.5
    times). With ``centres`` (a restart): those and the strain maximum."""
    bound = math.pi if theta_c_bound is None else theta_c_bound
    k = max(1, len(y) // 60)
    ys = np.convolve(y, np.ones(2 * k + 1) / (2 * k + 1), mode="same") if k > 1 else y
    peak = float(theta[int(np.argmax(ys))])
    if centres is None:
        cands = [*np.linspace(-bound, bound, 16, endpoint=theta_c_bound is not None), 0.0, peak]
        keep = 2
    else:
        cands, keep = [*centres, peak], 1
    cands = [c for c in cands if abs(c) <= bound]
    mid = 0.5 * (lo + hi) * 0.6
    costs = [cost_at(np.array([mid, c])) for c in cands]
    order = [int(i) for i in np.argsort(costs)[:keep]]
    order = [i for i in order if costs[i] <= 1.5 * costs[order[0]]]
    best = (math.inf, np.array([mid, 0.0]))
    for c in (cands[i] for i in order):
        for pr in np.linspace(lo, hi, 16):
            cost = cost_at(np.array([pr, c]))
            if cost < best[0]:
                best = (cost, np.array([pr, c]))
    return best[1]


@lru_cache(maxsize=4096)
def misfit_limit(dof: int, noise_dof: int, alpha: float = MISFIT_ALPHA) -> float:
    """The reduced chi-square above which a fit is poor: the ``1 - alpha`` quantile of
    ``F(dof, noise_dof / 1.94)`` (a mean of squared second differences of white noise has
    the variance of ``noise_dof / 1.94`` independent squares). ``scipy.special.fdtri`` is the
    quantile ``scipy.stats.f.ppf`` itself computes, without its ~40 us of argument handling."""
    return float(fdtri(max(dof, 1), max(noise_dof / 1.944, 1.0), 1.0 - alpha))


def _jumped(res: FitResult, warm: tuple) -> bool:
    """The fit's residual exceeds :data:`WARM_JUMP` times its warm start's (+1 microstrain)."""
    return res.residual_ue > WARM_JUMP * warm[2] + 1.0


class FrtmFitter:
    """Fits revolutions one after the other, warm-starting each from the last (per channel).

    Parameters
    ----------
    tire : tire parameters (``p0`` rounded to :data:`P0_QUANTUM_PA`, see :func:`fit_model`).
    strain_model : ``"bending"`` (default) or ``"paper"``.
    n_modes : modes of the responses (default :data:`itire.physics.frtm.DEFAULT_MODES`).
    model : a prebuilt :class:`FitModel` (overrides the three above).
    n_legendre : tangential-stress terms of the model (default :data:`N_LEGENDRE`).
    many_terms : the terms with many samples across the patch (:meth:`terms_for`; default
        :data:`MANY_TERMS`).

    The misfit test compares each revolution's residual variance with the channel's noise
    level pooled over its last :data:`NOISE_POOL` revolutions (median), so a revolution's
    own model error cannot raise its reference.
    """

    def __init__(
        self,
        tire: TireParams,
        strain_model: str = "bending",
        n_modes: int | None = None,
        model: FitModel | None = None,
        n_legendre: int = N_LEGENDRE,
        many_terms: int = MANY_TERMS,
    ) -> None:
        self.model = model if model is not None else fit_model(tire, strain_model, n_modes, n_legendre)
        self.many_terms = int(many_terms)
        self.tire = self.model.tire
        # channel -> (phi_r, theta_c, residual, Fz, contact_phi_r, contact_theta_c) of its last revolution
        self._warm: dict[str, tuple[float, float, float, float, float, float]] = {}
        # (channel, speed band) -> (contact_phi_r, dphi_r, dtheta_c) of its last polishes (_polish_offset)
        self._offsets: dict[tuple[str, int], deque[tuple[float, float, float]]] = {}
        self._noise: dict[str, deque[tuple[float, int]]] = {}
        # channel -> (theta_c, noise_ue) of its last angle-referenced revolutions (centre prior)
        self._centres: dict[str, deque[tuple[float, float]]] = {}
        # channel -> its pooled noise and its centre prior as last computed (dropped when the
        # histories above change: each is asked for several times a revolution)
        self._pooled: dict[str, tuple[float, int]] = {}
        self._prior: dict[str, CentrePrior] = {}
        self.last_fit: FitResult | None = None
        # (channel, its start before the last fit, the offset pool the fit added to): _reject_start
        self._undo: tuple[str, tuple | None, deque | None] | None = None
        self._rejected: dict[str, int] = {}  # channel -> its failed fits rejected as starts in a row

    def fit(self, rev: Revolution) -> FitResult:
        """Fit one revolution; raises EstimationError when it has too few samples."""
        warm = self._warm.get(rev.channel)
        omega = TWO_PI / rev.dt_turn_s if rev.dt_turn_s > 0 else 0.0
        # the first search stage starts where the last revolution's first stage ended (a
        # two-stage search: the polished patch of the last revolution can sit far off in the
        # uniform-tau cost, 80x the noise on a 120 km/h revolution: the search then stalled)
        start = None if warm is None else warm[4:6]
        terms, search = self.stages_for(rev, 0.15 if warm is None else warm[0])
        prior = self.centre_prior(rev)
        # a quiet channel's polish offsets (_polish_offset): per channel and speed band
        key = (rev.channel, self._speed_key(omega)) if search is not None and search > CONTACT_TERMS else None
        # a quiet channel's Fz from more terms (fz_terms_for): a further search from the fit's end
        fz_terms = self.fz_terms_for(rev, 0.15 if warm is None else warm[0])
        res = fit_revolution(
            self.model, rev.theta_rad, rev.strain_ue, start, omega, n_terms=terms, search_terms=search,
            start_fz_n=None if warm is None else warm[3], centre_prior=prior,
            polish_offset=None if key is None else self._polish_offset(self._offsets.get(key), search),
            fz_terms=fz_terms if fz_terms > terms else None,
        )  # fmt: skip
        if warm is not None and (not res.converged or _jumped(res, warm)):
            cold = fit_revolution(
                self.model, rev.theta_rad, rev.strain_ue, start, omega, n_terms=terms, centres=(start[1],),
                search_terms=search, centre_prior=prior,
            )  # fmt: skip
            if cold.residual_ue < res.residual_ue or (
                cold.converged and not res.converged and cold.residual_ue <= 1.001 * res.residual_ue
            ):
                res = cold
                if fz_terms > terms:
                    res = self._polish_fz(rev, res, omega, fz_terms, prior)
        self._warm[rev.channel] = (
            res.phi_r, res.theta_c, res.residual_ue, res.fz_n, res.contact_phi_r, res.contact_theta_c,
        )  # fmt: skip
        self._undo = (rev.channel, warm, None)
        if key is not None:
            offset = (res.phi_r - res.contact_phi_r, res.theta_c - res.contact_theta_c)
            if abs(offset[0]) <= POLISH_OFFSET_MAX_RAD and abs(offset[1]) <= POLISH_OFFSET_MAX_RAD:
                pool = self._offsets.setdefault(key, deque(maxlen=POLISH_OFFSET_POOL))
                pool.append((res.contact_phi_r, *offset))
                self._undo = (rev.channel, warm, pool)
        self.last_fit = res
        return res

    def warm_from(self, channel: str, res: FitResult) -> None:
        """Start the next fit of ``channel`` from ``res``, another fit of the same revolution's
        patch (the live lateral pair: the in-plane fit of the pair's mean, the same samples and
        contact patch as each rosette's): its patch (``phi_r``, ``theta_c``), its first stage's
        end and its Fz replace the channel's last revolution's; the channel's own last residual
        stays (the cold-retry test compares with it). Nothing before the channel's first fit
        (that one searches cold) or from a fit with a non-finite patch or Fz."""
        old = self._warm.get(channel)
        vals = (res.phi_r, res.theta_c, res.fz_n, res.contact_phi_r, res.contact_theta_c)
        if old is None or not all(math.isfinite(v) for v in vals):
            return
        self._warm[channel] = (
            res.phi_r, res.theta_c, old[2], res.fz_n, res.contact_phi_r, res.contact_theta_c,
        )  # fmt: skip

    def _reject_start(self, channel: str, res: FitResult) -> bool:
        """Keep a failed fit of ``channel`` from warm-starting the next revolution.

        Called for the last :meth:`fit` of ``channel`` when it failed its misfit test or did not
        converge. When its residual also jumped past :data:`WARM_JUMP` times its start's (+1
        microstrain: the jump that made :meth:`fit` retry), it sits in a wrong basin (a revolution
        across an abrupt change of load or speed, a transient): the channel keeps the start of
        the revolution before and the fit's polish offset leaves the pool. At most
        :data:`WARM_REJECT_MAX` revolutions in a row: a jump that lasts is the new normal (a
        model that stops fitting, clipping), whose fits are started from each other as before.
        Returns whether it rejected.

        Warm-started from a failed fit, the next revolutions stayed in its basin: a 90-130 km/h
        drive with instantaneous steps (``bench_scaling.py``'s) had one rosette wrong for six
        revolutions after a step (Fz -483 to 287 N at 527 N applied, residual 160-244
        microstrain, each ``poor_fit``): :meth:`fit`'s retry never ran, being judged against the
        failed start's own residual.
        """
        undo = self._undo
        if undo is None or undo[0] != channel or undo[1] is None:
            return False
        _, warm, pool = undo
        runs = self._rejected.get(channel, 0)
        if runs >= WARM_REJECT_MAX or not _jumped(res, warm):
            return False
        self._warm[channel] = warm
        if pool:
            pool.pop()
        self._undo = None
        self._rejected[channel] = runs + 1
        return True

    @staticmethod
    def _speed_key(omega: float) -> int:
        """The speed band (5 % wide, in log Omega) a polish offset belongs to."""
        return round(math.log(max(omega, 1e-3)) / math.log1p(POLISH_OFFSET_MOVE))

    @staticmethod
    def _polish_offset(pool, search: int | None) -> tuple[tuple[float, float, float], ...] | None:
        """Where the channel's recent polishes (at this speed band) ended from their first stages'
        ends, ``(contact_phi_r, dphi_r, dtheta_c)`` each, newest last (``pool``, from :meth:`fit`;
        at most :data:`POLISH_OFFSET_POOL`, each within :data:`POLISH_OFFSET_MAX_RAD`): the
        candidates of this revolution's polish start (:func:`fit_revolution` takes the one nearest
        its first stage's ``phi_r``), for a first stage of more than :data:`CONTACT_TERMS` terms.

        A quiet channel's ``many_terms`` stage is polished with 6 terms: the 6-term patch lies
        ~0.001-0.005 rad from the 5-term one (-0.0012 rad at 400 N, +0.005 at 1000 N, 10 km/h),
        19-47 s^2 away in the polish's cost: the polish took 4-8 evaluations from the first
        stage's end, 1-3 from the last revolution's offset (1 ue, 1 kHz 10 km/h: 6.6 -> 5.1
        evaluations a revolution, Fz and Fx rms unchanged to 3 digits). After a load change the
        last revolution's offset is another load's (the polish then took 6-13 evaluations); one
        from a recent revolution at this patch (within :data:`POLISH_OFFSET_MOVE`) is that load's
        (``docs/fit-performance.md``). None for a uniform-tau (:data:`CONTACT_TERMS`) first
        stage: with 3-4 terms from ~2-4 samples across the patch the polish then found other
        minima (90 km/h, 5 ue: Fx rms 10.1 -> 19.9 N)."""
        if not pool or search is None or search <= CONTACT_TERMS:
            return None
        return tuple(pool)

    def centre_prior(self, rev: Revolution) -> CentrePrior | None:
        """The patch-centre prior of an angle-referenced revolution (None without an angle
        reference, or before :data:`CENTRE_PRIOR_MIN` angle-referenced revolutions of the channel).

        With an angle reference the patch centre of a channel stays where its rosette is mounted:
        the prior is centred on the median ``theta_c`` of the channel's last :data:`NOISE_POOL`
        angle-referenced estimates that were neither ``poor_fit`` nor ``not_converged`` (the
        mount as the data place it: a rosette 1 deg off keeps its offset; one beyond the mount
        check's :data:`MOUNT_TOL_RAD` is flagged and gets no prior) with the width
        :data:`CENTRE_PRIOR_SD_RAD`, weighed by their pooled noise level (:meth:`estimate`
        keeps the history; :meth:`fit` alone neither adds to it nor, before it fills, uses it). With ~2-4
        samples across the patch (1 kHz above ~90 km/h) a revolution's own least squares can
        put the patch a fraction of a sample off (a lower cost at a wrong patch, Fz several
        percent off); the prior keeps it where the channel's other revolutions put it
        (``docs/topspeed.md`` section 2)."""
        hist = self._centres.get(rev.channel)
        if not rev.angle_referenced or hist is None or len(hist) < CENTRE_PRIOR_MIN:
            return None
        prior = self._prior.get(rev.channel)
        if prior is None:
            last = hist[-1][0]
            pi = math.pi  # _wrap(tc - last) inline: the same arithmetic without 32 calls
            centre = last + median([(tc - last + pi) % TWO_PI - pi for tc, _ in hist])
            noise = max(median([nz for _, nz in hist]), NOISE_FLOOR_UE)
            prior = self._prior[rev.channel] = CentrePrior(_wrap(centre), CENTRE_PRIOR_SD_RAD, noise)
        return prior

    def terms_for(self, rev: Revolution, phi_r: float) -> int:
        """Legendre terms of tau for the revolution's forces (at most the model's), by the samples
        across the patch (``2 phi_r / dtheta``) and the channel's pooled noise:

        ============================  ==================  ================================
        samples across the patch      terms               (1 kHz, 1 ue: the benchmark's speeds)
        ============================  ==================  ================================
        >= 12, noise <= 2 ue          6 (search with 5)   10 km/h; 10-30 km/h at 2 kHz
        >= 12                         ``many_terms`` (5)  10 km/h at 5 ue
        5.5 - 12, noise <= 2 ue       6                   30, 60 (1000 N) km/h
        4.5 - 12                      5                   60 km/h; 30 km/h at 5 ue
        3.2 - 4.5, noise <= 2 ue      4                   90 km/h (700, 1000 N)
        below                         3                   120 km/h; 90 km/h at 5 ue
        ============================  ==================  ================================

        The choice is the bias-variance trade that ``bench/bench_estimator_speed.py
        --decompose`` measures (``docs/estimator-bound.md``). The Legendre tau does not
        follow the brush model's adhesion/sliding jump, and the truncation biases Fz: the bias
        falls with more terms while the Cramer-Rao bound grows, the more so the fewer samples
        cross the patch; the bias does not depend on the noise, the variance goes with its
        square. 60 km/h, 1000 N, 1 ue: 5 terms bias 1.15 N, bound 0.44; 6 terms 0.37 and 0.53
        (Fx bound 1.57 -> 1.82 N): worth it at 1-2 ue, not at 5 ue (bound 2.2 -> 2.65 N).
        90 km/h, 700 N / +0.02: 3 terms 2.15 N and 0.63, 4 terms 0.07 and 0.72. With >= 12
        samples the 6th term costs no variance (10 km/h: Fz bound 0.090 N with 5 and with 6)
        and takes the bias from 0.11 to 0.04 N rms, but where it is searched ``phi_r`` trades
        off against the odd 6th term (noise-free paper test 1: the contact length -1.6 to
        -2.1 % off, 5 terms: within 0.6 %). So a quiet channel there searches the patch with
        ``many_terms`` first (the contact length comes from that search, :meth:`stages_for`)
        and polishes the forces with 6 terms from there (about twice the evaluations; a
        noisier channel, where the 6th term would not pay, is fitted in one search as before).
        ``FrtmFitter(tire, many_terms=6)`` searches 6 terms directly (the contact length then
        from 6). A model with more than :data:`SEARCH_TERMS` terms (``n_legendre=7,
        many_terms=7``) searches the patch with :data:`SEARCH_TERMS` and fits the forces with
        all, searching again (twice the evaluations)."""
        nmax = self.model.n_legendre
        across = 2.0 * phi_r * len(rev.strain_ue) / TWO_PI
        quiet = False
        if across >= FEW_PATCH_SAMPLES_QUIET:
            noise = self.pooled_noise(rev.channel)[0]
            quiet = math.isfinite(noise) and noise <= QUIET_NOISE_UE
        if across >= MANY_PATCH_SAMPLES:
            return min(max(self.many_terms, QUIET_MANY_TERMS) if quiet else self.many_terms, nmax)
        if quiet and across >= MANY_PATCH_SAMPLES_QUIET:
            return min(QUIET_MID_TERMS, nmax)
        if across >= FEW_PATCH_SAMPLES:
            return min(MID_TERMS, nmax)
        return min(QUIET_FEW_TERMS if quiet else FEW_TERMS, nmax)

    def stages_for(self, rev: Revolution, phi_r: float) -> tuple[int, int | None]:
        """``(terms, search_terms)`` of the revolution's fit (:func:`fit_revolution`): the forces'
        terms (:meth:`terms_for`) and the terms of a first search stage that gives the patch and
        the contact length (None: one search with all terms).

        * at most :data:`CONTACT_SEARCH_MAX_TERMS` terms (few samples across the patch): the
          patch from a :data:`CONTACT_TERMS`-term search;
        * more terms than ``many_terms`` with >= :data:`MANY_PATCH_SAMPLES` samples across
          (a quiet channel): the patch and the contact length from a ``many_terms`` search;
        * more than :data:`SEARCH_TERMS`: the patch from :data:`SEARCH_TERMS` terms."""
        terms = self.terms_for(rev, phi_r)
        if terms <= CONTACT_SEARCH_MAX_TERMS:
            return terms, CONTACT_TERMS
        across = 2.0 * phi_r * len(rev.strain_ue) / TWO_PI
        if across >= MANY_PATCH_SAMPLES and terms > self.many_terms:
            return terms, min(self.many_terms, SEARCH_TERMS)
        if terms > SEARCH_TERMS:
            return terms, SEARCH_TERMS
        return terms, None

    def fz_terms_for(self, rev: Revolution, phi_r: float) -> int:
        """Legendre terms of the fit that gives the revolution's Fz: :data:`FZ_TERMS` (7) on a
        quiet channel (<= :data:`QUIET_NOISE_UE`) with :data:`FZ_PATCH_SAMPLES` to
        :data:`FZ_PATCH_SAMPLES_MAX` samples across the patch (at most the model's terms), else
        :meth:`terms_for`'s.

        There the 6-term fit (:meth:`terms_for`) leaves the largest truncation bias in Fz
        beside its bound, and a 7th term takes most of it away at a small cost in Fz's bound
        but a large one in Fx's: noise-free fits of random brush-model conditions (Fz 300-1200
        N, slip +-0.03, mu_d 0.5-0.75, 30-120 km/h at 1 and 2 kHz) with 5.5-7 samples across
        the patch: Fz bias 0.47 -> 0.12 N rms, its bound at 1 ue 0.47 -> 0.50 N; Fx's bound
        1.6 -> 2.5 N. So Fz comes from a second fit with 7 terms started at the first fit's
        patch (``fit_revolution(fz_terms=)``: its first evaluation is the first fit's last one
        with the added column gathered; 2-6 more evaluations) and Fx, the contact length and the
        residual from the first. From 7-9 samples the 7th term was neutral on those conditions
        (0.31 -> 0.30 N), from 9-12 slightly better (0.22 -> 0.19 N) but worse on the
        benchmark's 30 km/h, 1 kHz levels (0.13 -> 0.18 N): the range stops at 9
        (``docs/estimator-bound.md``)."""
        terms = self.terms_for(rev, phi_r)
        across = 2.0 * phi_r * len(rev.strain_ue) / TWO_PI
        if not FZ_PATCH_SAMPLES <= across < FZ_PATCH_SAMPLES_MAX:
            return terms
        noise = self.pooled_noise(rev.channel)[0]
        if math.isfinite(noise) and noise <= QUIET_NOISE_UE:
            return max(terms, min(FZ_TERMS, self.model.n_legendre))
        return terms

    def _polish_fz(
        self, rev: Revolution, res: FitResult, omega: float, n_terms: int, prior: CentrePrior | None
    ) -> FitResult:
        """``res`` with ``fz_polished_n``, ``fz_polished_sd_n`` from a fit of ``n_terms`` tau terms
        started at its patch (unchanged but for the evaluations when that fit does not converge)."""
        pol = fit_revolution(
            self.model, rev.theta_rad, rev.strain_ue, (res.phi_r, res.theta_c), omega, n_terms=n_terms,
            centre_prior=prior,
        )  # fmt: skip
        n_eval = res.n_eval + pol.n_eval
        stages = (*res.stage_evals[:2], res.stage_evals[2] + pol.n_eval)
        if not (pol.converged and math.isfinite(pol.fz_n) and math.isfinite(pol.fz_sd_n)):
            return replace(res, n_eval=n_eval, stage_evals=stages)
        return replace(
            res, fz_polished_n=pol.fz_n, fz_polished_sd_n=pol.fz_sd_n, n_eval=n_eval, stage_evals=stages
        )

    def model_sd(self, rev: Revolution, res: FitResult) -> tuple[float, float]:
        """The fit's own resolution (N, 1 sigma) for Fz and Fx, added in quadrature to the
        statistical uncertainty: what noise-free simulated revolutions of a brush-model patch
        show (0.01-0.02 % of Fz with many samples across the patch, ~0.1-0.15 % with 3-5;
        Fx 1.5 times that, as a fraction of Fz). The Legendre tangential stress cannot follow the brush
        model's adhesion/sliding kink, and the patch falls differently on the sample grid in
        every revolution (``docs/estimator.md``)."""
        across = max(2.0 * res.phi_r * len(rev.strain_ue) / TWO_PI, 1e-9)
        rel = MODEL_REL_FLOOR + MODEL_REL_FEW * min(1.0, (6.0 / across) ** 2)
        fz = abs(res.fz_n) * rel
        return fz, 1.5 * fz

    def pooled_noise(self, channel: str) -> tuple[float, int]:
        """The channel's noise level (median over recent revolutions) and its pooled count."""
        hit = self._pooled.get(channel)
        if hit is not None:
            return hit
        pool = self._noise.get(channel)
        if not pool:
            return math.nan, 0
        hit = self._pooled[channel] = (float(median([s for s, _ in pool])), int(sum(d for _, d in pool)))
        return hit

    def estimate(self, rev: Revolution) -> Estimate:
        """An :class:`~itire.records.Estimate` (method ``frtm-fit``) for one revolution."""
        speed = TWO_PI * self.tire.R / rev.dt_turn_s if rev.dt_turn_s > 0 else math.nan  # Eq. 22
        nan = math.nan
        try:
            res = self.fit(rev)
        except EstimationError:
            return Estimate(
                rev.index, rev.channel, rev.t_start_s, rev.t_end_s, nan, nan, speed, "frtm-fit",
                flags=rev.flags | FLAG_SHORT, wheel=rev.wheel, t_peak_s=rev.t_peak_s,
                pressure_pa=self.tire.p0,
            )  # fmt: skip
        flags = rev.flags
        if not res.converged:
            flags |= FLAG_NOT_CONVERGED
        pool = self._noise.setdefault(rev.channel, deque(maxlen=NOISE_POOL))
        if math.isfinite(res.noise_ue) and res.noise_ue > 0:
            pool.append((res.noise_ue, res.noise_dof))
            self._pooled.pop(rev.channel, None)
        noise, noise_dof = self.pooled_noise(rev.channel)
        ref = max(noise, NOISE_FLOOR_UE) if math.isfinite(noise) else NOISE_FLOOR_UE
        misfit = res.rss / res.dof / ref**2
        x = rev.strain_ue
        tol = MODEL_TOL * float(x.max() - x.min())  # np.ptp's own two reductions
        if not res.rss / res.dof <= misfit_limit(res.dof, noise_dof) * ref**2 + tol**2:
            flags |= FLAG_POOR_FIT
        rejected = bool(flags & (FLAG_POOR_FIT | FLAG_NOT_CONVERGED)) and self._reject_start(rev.channel, res)
        if not rejected:
            self._rejected.pop(rev.channel, None)
        mz, mx = self.model_sd(rev, res)
        if rev.flags & FLAG_SATURATED:
            flags |= FLAG_POOR_FIT  # clipped samples: the strain model does not hold there
        if rev.angle_referenced and abs(res.theta_c) > MOUNT_TOL_RAD:
            flags |= FLAG_POOR_FIT  # the patch is not where the layout's mount angle puts it
        if rev.angle_referenced and not flags & (FLAG_POOR_FIT | FLAG_NOT_CONVERGED):
            # a good angle-referenced fit: its patch centre joins the channel's centre prior
            hist = self._centres.setdefault(rev.channel, deque(maxlen=NOISE_POOL))
            hist.append((res.theta_c, ref))
            self._prior.pop(rev.channel, None)
        return Estimate(
            revolution=rev.index,
            channel=rev.channel,
            t_start_s=rev.t_start_s,
            t_end_s=rev.t_end_s,
            fz_n=res.fz_reported_n,
            fx_n=res.fx_n,
            speed_mps=speed,
            method="frtm-fit",
            patch_half_angle_rad=res.contact_phi_r,
            contact_length_m=2.0 * self.tire.R * math.sin(res.contact_phi_r),
            residual_ue=res.residual_ue,
            flags=flags,
            wheel=rev.wheel,
            t_peak_s=rev.t_peak_s + res.theta_c * rev.dt_turn_s / TWO_PI,
            fz_sd_n=math.hypot(res.fz_reported_sd_n, mz),
            fx_sd_n=math.hypot(res.fx_sd_n, mx),
            noise_ue=noise,
            misfit=misfit,
            pressure_pa=self.tire.p0,
        )
