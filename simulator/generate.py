"""Generate strain records from a scenario, with the truth table of what was applied.

Time and angle
    At ``t = 0`` the reference rosette ``r1`` is at ``phi = start_angle_rad`` (default
    ``-pi``). Truth revolution ``i`` (0-based) spans ``r1``'s angle from
    ``start_angle_rad + 2 pi i`` to ``start_angle_rad + 2 pi (i + 1)``: with the default it
    is centred on the contact-patch passage of ``r1`` (``phi = 0``). Segment ``k``'s loads
    hold for its whole revolutions; loads change only at revolution boundaries. Within a
    segment the peripheral speed is ``V(tau) = speed_mps + accel_mps2 tau`` (``tau`` from
    the segment start), integrated exactly: the rolled distance ``s = V0 tau + a tau^2/2``
    and the angle ``s / R``. The truth's ``speed_mps`` is ``2 pi R / (t_end - t_start)``.
    Samples are at ``t_j = j / sample_rate_hz`` for every ``t_j`` before the end of the last
    revolution. The record's ``angle_rad`` is ``r1``'s angle wrapped to [-pi, pi); rosette
    ``rX`` is at ``phi = angle_rad + mount_angle_rad``.

Strain (circumferential grid)
    Per segment: the contact loads (:mod:`itire.physics.contact`), the modal table at the
    segment's mean angular speed, the strain Fourier coefficients (:func:`frtm.strain_fourier`,
    model ``scenario.strain_model``), one periodic grid of ``scenario.grid_points`` points
    (:func:`frtm.grid_from_fourier`) and linear interpolation at each gauge's ``phi``
    (:func:`frtm.sample_periodic`), the same grid for all rosettes. With 400 modes and
    16384 points the interpolation error is below 0.05 % of the peak (tested).

Slip angle (:mod:`itire.physics.lateral`)
    A revolution with a slip angle ``alpha != 0`` (a segment's ``slip_angle_rad``, steady or
    one value per revolution) solves the combined-slip patch
    (:func:`~itire.physics.lateral.lateral_patch`) at the segment's load, friction and mean speed,
    carrying the longitudinal force the segment's ``slip_ratio`` gives in pure slip (it must
    stay below ``mu_d fz_n``). The in-plane strain then comes from that patch's line loads
    (:meth:`~itire.physics.lateral.LateralPatch.contact_loads`: the longitudinal stress that
    shares the friction budget with ``q_y``), and each rosette's ``circ`` grid gains the band's
    lateral bending strain :func:`~itire.physics.lateral.lateral_strain_grid_ue` at its lateral
    offset in ISO ``y`` (:func:`itire.layout.lateral_offset_y_m` with the scenario's ``side``:
    outboard is +y on a left wheel, -y on a right one), on the same grid and interpolation.
    The truth's ``slip_angle_rad``, ``fy_n`` (+ left) and ``mz_nm`` (+ counter-clockwise from
    above) are the patch's; a revolution with ``alpha = 0`` is the in-plane brush alone (Fy,
    Mz 0). Consecutive revolutions with the same slip angle share one patch and one grid.

Lateral and diagonal grids (a simple documented model, not FRTM physics)
    ``lat = -lateral_poisson * circ + lateral_offset_ue`` (``circ`` with its lateral bending
    part: the Poisson contraction of what the circumferential grid sees) (default Poisson-like ratio 0.3,
    an optional constant such as an inflation strain), and the 45-degree grid from the
    strain transformation ``diag = (circ + lat) / 2 + shear_ue / 2`` (engineering shear
    ``gamma``; 0 for straight running).

Measurement chain (``scenario.measurement``)
    Ideal: the record holds the model strain. Otherwise, per channel,
    ``eps + offset_ue + offset_j + drift_ue_per_s t + noise`` (``offset_j`` ~ N(0,
    ``offset_spread_ue``) per channel, noise ~ N(0, ``noise_ue_rms``) white, all from
    ``numpy.random.default_rng(seed)``) goes through the quarter bridge and the ADC
    (:mod:`itire.daq.bridge`); the record holds the exact inverse of the counts, and the int32
    counts (N, C) are kept in the result.
"""

from __future__ import annotations

import csv
import math
from bisect import bisect_right
from dataclasses import dataclass, fields
from functools import lru_cache
from pathlib import Path

import numpy as np

from itire.daq import bridge
from itire.errors import ConfigError, DataError, ModelError
from itire.layout import lateral_offset_y_m
from itire.physics import frtm
from itire.physics import lateral as lateral_model
from itire.physics.contact import ContactLoads, line_loads, patch_half_angle
from itire.records import StrainRecord, TruthRevolution
from itire.simulator.scenario import Scenario, Segment
from itire.strain_csv import write_table_atomic

TRUTH_COLUMNS: tuple[str, ...] = tuple(f.name for f in fields(TruthRevolution))
# Columns a truth table may lack (files written before the lateral model): read as 0.
TRUTH_OPTIONAL: frozenset[str] = frozenset({"slip_angle_rad", "fy_n", "mz_nm"})


@dataclass(frozen=True, slots=True)
class SimulationResult:
    """The output of :func:`simulate`.

    Attributes
    ----------
    record : the strain record (channels ``scenario.layout.channels``, with ``angle_rad``).
    truth : one :class:`TruthRevolution` per revolution.
    counts : (N, C) int32 ADC counts, ``None`` for the ideal measurement.
    saturated : (N, C) bool, samples at the ADC rails (``None`` when ideal).
    loads : the contact loads of each steady run: a segment, or each run of revolutions with
        one slip angle.
    scenario : the scenario simulated.
    """

    record: StrainRecord
    truth: tuple[TruthRevolution, ...]
    counts: np.ndarray | None
    scenario: Scenario
    saturated: np.ndarray | None = None
    loads: tuple[ContactLoads, ...] = ()


@dataclass(frozen=True, slots=True)
class _Timeline:
    t_start: np.ndarray  # (Nrev,) revolution start times, s
    t_end: np.ndarray  # (Nrev,)
    seg_of_rev: np.ndarray  # (Nrev,) segment index
    seg_t0: np.ndarray  # (Nseg,) segment start times
    seg_t1: np.ndarray  # (Nseg,) segment end times


def _distance_time(d: np.ndarray, v0: float, a: float) -> np.ndarray:
    """Time to roll distance ``d`` from speed ``v0`` with acceleration ``a`` (stable form)."""
    return 2.0 * d / (v0 + np.sqrt(v0 * v0 + 2.0 * a * d))


def timeline(scenario: Scenario) -> _Timeline:
    """Revolution boundaries of a scenario (exact under constant acceleration)."""
    circ = 2.0 * math.pi * scenario.tire.R
    t_start, t_end, seg_of_rev, seg_t0, seg_t1 = [], [], [], [], []
    t0 = 0.0
    for k, seg in enumerate(scenario.segments):
        d_total = circ * seg.revolutions
        if seg.speed_mps**2 + 2.0 * seg.accel_mps2 * d_total <= 0:
            raise ConfigError(
                f"{scenario.name}: segments[{k}]: the speed reaches zero within the segment "
                f"(speed_mps {seg.speed_mps}, accel_mps2 {seg.accel_mps2})"
            )
        taus = _distance_time(circ * np.arange(seg.revolutions + 1), seg.speed_mps, seg.accel_mps2)
        t_start.append(t0 + taus[:-1])
        t_end.append(t0 + taus[1:])
        seg_of_rev.append(np.full(seg.revolutions, k))
        seg_t0.append(t0)
        t0 = t0 + float(taus[-1])
        seg_t1.append(t0)
    return _Timeline(
        np.concatenate(t_start), np.concatenate(t_end), np.concatenate(seg_of_rev),
        np.array(seg_t0), np.array(seg_t1),
    )  # fmt: skip


def segment_loads(scenario: Scenario, seg: Segment) -> ContactLoads:
    """The contact loads of one segment (patch law, brush model)."""
    phi_r = patch_half_angle(seg.fz_n, scenario.tire, scenario.contact)
    return line_loads(seg.fz_n, seg.slip_ratio, seg.mu_s, seg.mu_d, phi_r, scenario.tire, scenario.contact)


@lru_cache(maxsize=64)
def _modal_table(tire, omega_rad_s: float, n_modes: int) -> frtm.ModalTable:
    return frtm.modal_table(tire, omega_rad_s, n_modes)


def strain_fourier_symmetric(
    table: frtm.ModalTable,
    phi0: np.ndarray,
    Qv: np.ndarray,
    Qw: np.ndarray,
    model: str = "bending",
    y: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`frtm.strain_fourier` for load angles symmetric about 0, with half the trigonometry.

    The patch midpoints pair up as ``(phi_j, -phi_j)``, so
    ``sum_i Q_i cos(n phi_i) = sum_j cos(n phi_j)(Q_j + Q_j')`` and
    ``sum_i Q_i sin(n phi_i) = sum_j sin(n phi_j)(Q_j - Q_j')``; the damping phase ``n gamma_n``
    is applied afterwards by the angle-addition formulas. Falls back to
    :func:`frtm.strain_fourier` when the angles are not symmetric. Same result to rounding.
    """
    phi0 = np.asarray(phi0, float)
    P = len(phi0)
    if P < 2 or not np.allclose(phi0[::-1], -phi0, rtol=0.0, atol=1e-14):
        return frtm.strain_fourier(table, phi0, Qv, Qw, model, y)
    h = P // 2
    pos = phi0[P - h :]  # phi_j > 0, paired with phi0[h - 1 - j] = -phi_j
    Qv, Qw = np.asarray(Qv, float), np.asarray(Qw, float)
    qv_p, qv_m = Qv[P - h :], Qv[:h][::-1]
    qw_p, qw_m = Qw[P - h :], Qw[:h][::-1]
    a = np.outer(table.n, pos)
    c_q = np.cos(a) @ np.column_stack([qv_p + qv_m, qw_p + qw_m])  # (N+1, 2)
    s_q = np.sin(a) @ np.column_stack([qv_p - qv_m, qw_p - qw_m])
    if P % 2:  # the centre point phi = 0
        c_q += np.array([Qv[h], Qw[h]])
    cg, sg = np.cos(table.ngamma)[:, None], np.sin(table.ngamma)[:, None]
    C = c_q * cg - s_q * sg  # sum Q cos(n phi0 + n gamma)
    S = s_q * cg + c_q * sg  # sum Q sin(n phi0 + n gamma)
    Sv, Cv, Sw, Cw = S[:, 0], C[:, 0], S[:, 1], C[:, 1]
    K = (table.tire.y if y is None else y) / table.tire.R**2
    wn = frtm.strain_weight(table.n, model) * K
    alpha = wn * (table.A1 * Sv - table.A2 * Cw)  # as frtm.strain_fourier (Eq. 14 / Eq. 15)
    beta = wn * (-table.A1 * Cv - table.A2 * Sw)
    return alpha, beta


def segment_patch(
    scenario: Scenario, seg: Segment, slip_angle_rad: float, speed_mps: float
) -> lateral_model.LateralPatch:
    """The combined-slip patch of a segment at one slip angle (ISO, rad) and speed (m/s).

    The longitudinal force is the one the segment's slip ratio gives in pure slip. Raises
    ConfigError (naming the scenario) when the patch cannot carry it (``|Fx| >= mu_d Fz``).
    """
    fx = segment_loads(scenario, seg).fx_n
    try:
        return lateral_model.lateral_patch(
            scenario.tire, seg.fz_n, fx, slip_angle_rad, speed_mps=speed_mps, contact=scenario.contact,
            mu_s=seg.mu_s, mu_d=seg.mu_d,
        )  # fmt: skip
    except ModelError as exc:
        raise ConfigError(
            f"{scenario.name}: a segment with fz_n {seg.fz_n:g} N, slip_ratio {seg.slip_ratio:g} and a slip "
            f"angle: {exc}"
        ) from None


def _runs(seg: Segment) -> list[tuple[int, int, float]]:
    """``(j0, j1, alpha)``: the segment's revolutions ``j0 <= j < j1`` with one slip angle."""
    out: list[tuple[int, int, float]] = []
    for j in range(seg.revolutions):
        a = seg.slip_angle(j)
        if out and out[-1][2] == a:
            out[-1] = (out[-1][0], j + 1, a)
        else:
            out.append((j, j + 1, a))
    return out


def segment_fourier(scenario: Scenario, seg: Segment, loads: ContactLoads, omega_rad_s: float):
    """Strain Fourier coefficients (alpha, beta) in microstrain for one segment."""
    table = _modal_table(scenario.tire, float(omega_rad_s), scenario.modes)
    alpha, beta = strain_fourier_symmetric(table, loads.phi0, loads.Qv, loads.Qw, scenario.strain_model)
    return alpha * 1e6, beta * 1e6


def simulate(scenario: Scenario, seed: int | None = 0, progress: bool = False) -> SimulationResult:
    """Simulate a scenario: strain record, truth table and (when not ideal) ADC counts.

    Parameters
    ----------
    scenario : a validated :class:`Scenario`.
    seed : seed of the measurement noise and per-channel offsets (``None``: fresh entropy).
    progress : show a tqdm progress bar on stderr (per segment).
    """
    scenario.validate(scenario.name)
    tire = scenario.tire
    R = tire.R
    tl = timeline(scenario)
    fs = scenario.sample_rate_hz
    t_total = float(tl.seg_t1[-1])
    n = int(math.floor(t_total * fs))
    if n / fs < t_total:
        n += 1
    time_s = np.arange(n) / fs
    channels = scenario.layout.channels
    strain = np.empty((n, len(channels)))
    angle = np.empty(n)
    nu = scenario.lateral_poisson
    all_loads = []
    truth = []
    rev0 = 0
    bounds = np.searchsorted(time_s, tl.seg_t0, side="left")
    bounds = np.append(bounds, n)
    segments = scenario.segments
    iterator = range(len(segments))
    bar = None
    if progress:
        try:
            from tqdm import tqdm
        except ImportError:  # tqdm comes with the report extra: no bar without it
            tqdm = None
        if tqdm is not None:
            bar = tqdm(total=len(segments), unit="segment", desc=scenario.name, leave=False, disable=None)
    offsets_y = {ros.name: lateral_offset_y_m(ros, scenario.side) for ros in scenario.layout.rosettes}
    for k in iterator:
        seg = segments[k]
        t0, t1 = float(tl.seg_t0[k]), float(tl.seg_t1[k])
        omega_mean = 2.0 * math.pi * seg.revolutions / (t1 - t0)
        i0, i1 = int(bounds[k]), int(bounds[k + 1])
        tau = time_s[i0:i1] - t0
        theta = (seg.speed_mps * tau + 0.5 * seg.accel_mps2 * tau * tau) / R  # exact angle rolled
        a = np.mod(scenario.start_angle_rad + theta + math.pi, 2.0 * math.pi) - math.pi
        a[a >= math.pi] -= 2.0 * math.pi
        angle[i0:i1] = a
        for j0, j1, slip in _runs(seg):
            patch = None
            if slip == 0.0:
                loads = segment_loads(scenario, seg)
            else:
                patch = segment_patch(scenario, seg, slip, omega_mean * R)
                loads = patch.contact_loads()
            all_loads.append(loads)
            alpha, beta = segment_fourier(scenario, seg, loads, omega_mean)
            grid = frtm.grid_from_fourier(alpha, beta, scenario.grid_points)
            # the samples of revolutions j0 .. j1 - 1 (the whole segment when steady)
            g0 = i0 if j0 == 0 else int(np.searchsorted(time_s, tl.t_start[rev0 + j0], side="left"))
            g1 = i1 if j1 == seg.revolutions else int(np.searchsorted(time_s, tl.t_start[rev0 + j1]))
            ag = a[g0 - i0 : g1 - i0]
            lat_grids: dict[float, np.ndarray] = {}
            col = 0
            cache: dict[tuple[float, float], np.ndarray] = {}
            for ros in scenario.layout.rosettes:
                z = offsets_y[ros.name] if patch is not None else 0.0
                key = (ros.mount_angle_rad, z)
                circ = cache.get(key)
                if circ is None:
                    g = grid
                    if z != 0.0:
                        lg = lat_grids.get(z)
                        if lg is None:
                            lg = lateral_model.lateral_strain_grid_ue(
                                scenario.tire, patch, scenario.grid_points, z, speed_mps=omega_mean * R
                            )
                            lat_grids[z] = lg
                        g = grid + lg
                    circ = frtm.sample_periodic(g, ag + ros.mount_angle_rad)
                    cache[key] = circ
                lat = -nu * circ + scenario.lateral_offset_ue
                for gname in ros.grids:
                    if gname == "circ":
                        strain[g0:g1, col] = circ
                    elif gname == "lat":
                        strain[g0:g1, col] = lat
                    else:  # diag: 45-degree strain transformation
                        strain[g0:g1, col] = 0.5 * (circ + lat) + 0.5 * scenario.shear_ue
                    col += 1
            for j in range(j0, j1):
                i = rev0 + j
                ts, te = float(tl.t_start[i]), float(tl.t_end[i])
                truth.append(
                    TruthRevolution(
                        revolution=i,
                        t_start_s=ts,
                        t_end_s=te,
                        fz_n=loads.fz_n,
                        fx_n=loads.fx_n,
                        speed_mps=2.0 * math.pi * R / (te - ts),
                        patch_half_angle_rad=loads.phi_r,
                        slip_angle_rad=slip,
                        fy_n=0.0 if patch is None else float(patch.fy_n),
                        mz_nm=0.0 if patch is None else float(patch.mz_nm),
                    )
                )
        rev0 += seg.revolutions
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    counts = sat = None
    m = scenario.measurement
    if not m.ideal:
        p = m.bridge
        rng = np.random.default_rng(seed)
        offsets = m.offset_ue + (
            m.offset_spread_ue * rng.standard_normal(len(channels)) if m.offset_spread_ue > 0 else 0.0
        )
        measured = strain + offsets + m.drift_ue_per_s * time_s[:, None]
        if m.noise_ue_rms > 0:
            measured += m.noise_ue_rms * rng.standard_normal(strain.shape)
        counts = bridge.counts_from_strain(measured, p)
        sat = bridge.saturated(counts, p)
        strain = bridge.strain_from_counts(counts, p)
    record = StrainRecord(
        time_s=time_s,
        strain_ue=strain,
        channels=channels,
        angle_rad=angle,
        source=f"simulator:{scenario.name}",
    )
    return SimulationResult(
        record=record,
        truth=tuple(truth),
        counts=counts,
        scenario=scenario,
        saturated=sat,
        loads=tuple(all_loads),
    )


# ---------------------------------------------------------------------------------------------
# Truth table I/O
# ---------------------------------------------------------------------------------------------


def write_truth_csv(truth: tuple[TruthRevolution, ...] | list[TruthRevolution], path: str | Path) -> None:
    """Write the truth table (``revolution, t_start_s, t_end_s, fz_n, fx_n, speed_mps,
    patch_half_angle_rad, slip_angle_rad, fy_n, mz_nm``) atomically."""
    data = np.array([[getattr(r, c) for c in TRUTH_COLUMNS] for r in truth], dtype=float).reshape(
        -1, len(TRUTH_COLUMNS)
    )
    fmt = ["%d", "%.9f", "%.9f"] + ["%.9g"] * (len(TRUTH_COLUMNS) - 3)
    write_table_atomic(path, TRUTH_COLUMNS, data, fmt)


def read_truth_csv(path: str | Path) -> tuple[TruthRevolution, ...]:
    """Read a truth table written by :func:`write_truth_csv`; errors name file, row, column."""
    p = Path(path)
    try:
        with p.open(newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise DataError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if not rows:
        raise DataError(f"{p}: empty file (expected a header {','.join(TRUTH_COLUMNS)})")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in TRUTH_COLUMNS if c not in header and c not in TRUTH_OPTIONAL]
    if missing:
        raise DataError(f"{p}: missing column(s) {', '.join(missing)}")
    idx = [header.index(c) if c in header else -1 for c in TRUTH_COLUMNS]
    out = []
    for k, row in enumerate(rows[1:], start=1):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise DataError(f"{p}: row {k}: {len(row)} fields, expected {len(header)}")
        vals = []
        for c, j in zip(TRUTH_COLUMNS, idx, strict=True):
            if j < 0:
                vals.append(0.0)
                continue
            try:
                v = float(row[j])
            except ValueError:
                raise DataError(f"{p}: column {c!r}, row {k}: not a number: {row[j].strip()!r}") from None
            if not math.isfinite(v):
                raise DataError(f"{p}: column {c!r}, row {k}: not a finite number")
            vals.append(v)
        out.append(TruthRevolution(int(vals[0]), *vals[1:]))
    return tuple(out)


def truth_for_time(
    truth: tuple[TruthRevolution, ...] | list[TruthRevolution], t_s: float
) -> TruthRevolution | None:
    """The revolution whose ``[t_start_s, t_end_s)`` holds ``t_s`` (``None`` outside)."""
    starts = [r.t_start_s for r in truth]
    i = bisect_right(starts, t_s) - 1
    if i < 0:
        return None
    r = truth[i]
    return r if r.t_start_s <= t_s < r.t_end_s else None
