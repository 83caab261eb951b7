"""Compiled inner loops (numba) of the factors that run at every linearisation.

The handheld factor graph evaluates each SCAN's, TURN's and MOVE's phase factor some ten times
per update and hypothesis; in numpy each evaluation is some fifty array operations on a few
hundred reads, so its cost is numpy's per-call overhead, not arithmetic. One fused loop over
the reads does the same work in a few microseconds. The model and its Jacobian are documented
where they are used, in ``fg_rfid/factors/`` (``arc_phase.arc_phase_residual``,
``interval.interval_phase_residual``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

import fg_rfid._numba_cache  # noqa: F401 - the compiled kernels' cache folder, set before they are decorated

from fg_rfid import levenberg_marquardt as lm

#: Robust losses, by code: plain whitening, Huber, Cauchy.
GAUSSIAN, HUBER, CAUCHY = 0, 1, 2


@njit(cache=True)
def arc_phase(
    pose_a: np.ndarray, pose_b: np.ndarray, moving: bool, radius: float, target: np.ndarray,
    offsets: np.ndarray, wobble: np.ndarray, heading: np.ndarray,
    phase: np.ndarray, wavenumber: np.ndarray, rot: np.ndarray, run: np.ndarray, fraction: np.ndarray,
    basis: np.ndarray, heading_basis: np.ndarray, sigma: np.ndarray,
    wrap: float, loss: int, threshold: float, jac: np.ndarray,
) -> np.ndarray:
    """Whitened, robust residuals of the reads; with ``jac`` of shape (n, width) (zeros on
    entry), their Jacobian in the layout of ``fg_rfid.factors.arc_phase._ArcLayout``. ``wobble`` and
    ``heading`` are empty when not modelled, ``wrap`` <= 0 keeps residuals unwrapped; with
    ``sigma`` all ones and ``loss`` GAUSSIAN the raw residuals and Jacobian come out."""
    n = phase.size
    out = np.empty(n)
    want = jac.shape[0] == n
    tdim = target.size
    n_wobble, n_heading = wobble.size, heading.size
    c_pose_b = 3 if moving else -1
    c_radius = 6 if moving else 3
    c_target = c_radius + 1
    c_offsets = c_target + tdim
    c_wobble = c_offsets + offsets.size
    c_heading = c_wobble + n_wobble
    ca, sa = math.cos(pose_a[2]), math.sin(pose_a[2])
    cb, sb = (math.cos(pose_b[2]), math.sin(pose_b[2])) if moving else (0.0, 0.0)
    # A Point3 target's third coordinate is its squared height above the device's plane
    # (fg_rfid.factors.arc_phase): the range is linear in it, also at zero height.
    height2 = target[2] if tdim == 3 else 0.0
    for i in range(n):
        psi = pose_a[2] + rot[i]
        for j in range(n_heading):
            psi += heading_basis[i, j] * heading[j]
        cp, sp = math.cos(psi), math.sin(psi)
        dx = (target[0] - pose_a[0]) - radius * cp
        dy = (target[1] - pose_a[1]) - radius * sp
        f = 0.0
        if moving:
            f = fraction[i]
            dx -= f * (pose_b[0] - pose_a[0])
            dy -= f * (pose_b[1] - pose_a[1])
        d = math.sqrt(max(dx * dx + dy * dy + height2, 1e-12))
        k = wavenumber[i]
        r = phase[i] - k * d - offsets[run[i]]
        for j in range(n_wobble):
            r -= k * basis[i, j] * wobble[j]
        if wrap > 0.0:
            r = (r + 0.5 * wrap) % wrap - 0.5 * wrap
        # Robust whitening (fg_rfid.factors.robust.robust_whiten): 0.5 out^2 = rho(r / sigma).
        e = r / sigma[i]
        a = abs(e)
        de = 1.0
        if loss == HUBER and a > threshold:
            rho = math.sqrt(2.0 * threshold * a - threshold * threshold)
            e = rho if e > 0 else -rho
            de = threshold / rho
        elif loss == CAUCHY:
            z = (a / threshold) ** 2
            lg = math.log1p(z)
            root = math.sqrt(lg)
            e = threshold * root if e > 0 else -threshold * root
            de = 1.0 - 0.75 * z if z < 1e-8 else (a / threshold) / ((1.0 + z) * root)
        out[i] = e
        if not want:
            continue
        s = de / sigma[i]
        # d r / d P = k (T - P) / d: moving the device towards the tag shortens the path.
        scale = k / max(d, 1e-9)
        gx, gy = scale * dx, scale * dy
        jac[i, c_target] = -gx * s
        jac[i, c_target + 1] = -gy * s
        if tdim == 3:
            jac[i, c_target + 2] = -0.5 * scale * s
        jac[i, c_radius] = (gx * cp + gy * sp) * s
        h_heading = radius * (gy * cp - gx * sp) * s
        # Local tangent space: d c / d (dx, dy) = R(theta), so d r / d (dx, dy) = g' R(theta).
        along, across = (gx * ca + gy * sa) * s, (gy * ca - gx * sa) * s
        if moving:
            jac[i, 0] = (1.0 - f) * along
            jac[i, 1] = (1.0 - f) * across
            jac[i, c_pose_b] = f * (gx * cb + gy * sb) * s
            jac[i, c_pose_b + 1] = f * (gy * cb - gx * sb) * s
        else:
            jac[i, 0] = along
            jac[i, 1] = across
        jac[i, 2] = h_heading
        jac[i, c_offsets + run[i]] = -s
        for j in range(n_wobble):
            jac[i, c_wobble + j] = -k * basis[i, j] * s
        for j in range(n_heading):
            jac[i, c_heading + j] = h_heading * heading_basis[i, j]
    return out



# -- Arc phase factors, batched (fg_rfid.factors.arc_phase.ArcPhaseBatch) -----------------------


@njit(cache=True)
def arc_phase_batch(
    x: np.ndarray, key_start: np.ndarray, moving: np.ndarray, target_dim: np.ndarray,
    read_start: np.ndarray, phase: np.ndarray, wavenumber: np.ndarray, rot: np.ndarray, run: np.ndarray,
    fraction: np.ndarray, sigma: np.ndarray, n_runs: np.ndarray,
    basis: np.ndarray, basis_start: np.ndarray, n_wobble: np.ndarray,
    heading_basis: np.ndarray, heading_start: np.ndarray, n_heading: np.ndarray,
    wrap: np.ndarray, loss: np.ndarray, threshold: np.ndarray,
    columns: np.ndarray, column_start: np.ndarray, hessian: np.ndarray, gradient: np.ndarray,
) -> float:
    """Every arc phase factor of a dense problem in one call: the factors' error at the flat
    state ``x``, and, unless ``hessian`` is empty, each factor's ``J'J`` and ``-J'r`` added at
    its ``columns``. Factor ``f`` reads its variables at ``key_start[f]`` (pose a, pose b or -1,
    radius, target, nuisance), its reads at ``read_start[f]:read_start[f + 1]`` and its spline
    bases, flattened row by row, from ``basis_start[f]`` and ``heading_start[f]``; the residual
    and Jacobian are :func:`arc_phase`'s."""
    total = 0.0
    want = hessian.shape[0] > 0
    no_pose = np.zeros(3)
    for f in range(key_start.shape[0]):
        lo, hi = read_start[f], read_start[f + 1]
        n = hi - lo
        sa, sb, sr, st, sn = key_start[f, 0], key_start[f, 1], key_start[f, 2], key_start[f, 3], key_start[f, 4]
        m, k, h = n_runs[f], n_wobble[f], n_heading[f]
        pose_b = x[sb:sb + 3] if moving[f] else no_pose
        nuisance = x[sn:sn + m + k + h]
        c0, c1 = column_start[f], column_start[f + 1]
        jac = np.zeros((n, c1 - c0)) if want else np.zeros((0, 0))
        r = arc_phase(
            x[sa:sa + 3], pose_b, moving[f], x[sr], x[st:st + target_dim[f]], nuisance[:m], nuisance[m:m + k],
            nuisance[m + k:], phase[lo:hi], wavenumber[lo:hi], rot[lo:hi], run[lo:hi],
            fraction[lo:hi] if moving[f] else fraction[:0],
            basis[basis_start[f]:basis_start[f] + n * k].reshape((n, k)),
            heading_basis[heading_start[f]:heading_start[f] + n * h].reshape((n, h)),
            sigma[lo:hi], wrap[f], loss[f], threshold[f], jac,
        )
        total += 0.5 * np.dot(r, r)
        if not want:
            continue
        information = jac.T @ jac
        descent = jac.T @ r
        cols = columns[c0:c1]
        for a in range(cols.size):
            # A JacobianFactor (A, b) of a whitened residual r has A = J, b = -r.
            gradient[cols[a]] -= descent[a]
            for b in range(cols.size):
                hessian[cols[a], cols[b]] += information[a, b]
    return total



# -- RSSI of a SCAN (fg_rfid.factors.arc_priors) ---------------------------------------------


@njit(cache=True)
def rssi_range_rows(pose: np.ndarray, radius: np.ndarray, target: np.ndarray, reference: np.ndarray,
                    rssi: np.ndarray, sigma: np.ndarray, closest: float,
                    db_per_decade: float) -> tuple[np.ndarray, np.ndarray]:
    """The loop of ``fg_rfid.factors.arc_priors.rssi_range_residual`` over SCANs (documented
    there): residuals (F,) and Jacobians (F, 3 + 1 + dim + 1)."""
    n, tdim = pose.shape[0], target.shape[1]
    r = np.empty(n)
    jac = np.zeros((n, 5 + tdim))
    for f in range(n):
        dx, dy = target[f, 0] - pose[f, 0], target[f, 1] - pose[f, 1]
        height2 = target[f, 2] if tdim == 3 else 0.0
        centre_range = max(math.hypot(dx, dy), 1e-9)
        ux, uy = dx / centre_range, dy / centre_range
        ahead = centre_range - radius[f]
        active = ahead > closest
        ahead = max(ahead, closest)
        rng = math.sqrt(max(ahead * ahead + height2, closest * closest))
        active_height = ahead * ahead + height2 > closest * closest
        active = active and active_height
        r[f] = (rssi[f] - reference[f] + db_per_decade * math.log10(rng)) / sigma[f]
        # d r / d range, and d range / d ahead = ahead / range, d range / d u = 1 / (2 range).
        slope = db_per_decade / (math.log(10.0) * rng * sigma[f])
        along = slope * ahead / rng if active else 0.0
        c, s = math.cos(pose[f, 2]), math.sin(pose[f, 2])
        jac[f, 0] = -along * (ux * c + uy * s)
        jac[f, 1] = -along * (uy * c - ux * s)
        jac[f, 3] = -along
        jac[f, 4] = along * ux
        jac[f, 5] = along * uy
        if tdim == 3 and active_height:
            jac[f, 6] = 0.5 * slope / rng
        jac[f, 4 + tdim] = -1.0 / sigma[f]
    return r, jac

# -- GTSAM's Pose2 priors and between factors (fg_rfid.dense_lm) -----------------------------


@njit(cache=True)
def pose2_logmap(x: float, y: float, c: float, s: float) -> tuple[float, float, float]:
    """``Pose2::Logmap`` of the pose ``(x, y)``, rotation ``(cos, sin)``, as GTSAM computes it."""
    w = math.atan2(s, c)
    if abs(w) < 1e-10:
        return x, y, w
    c_1 = c - 1.0
    det = c_1 * c_1 + s * s
    # R_PI_2 (R' t - t)
    ux, uy = c * x + s * y - x, -s * x + c * y - y
    return (w / det) * -uy, (w / det) * ux, w


@njit(cache=True)
def _pose2_logmap_derivative(v0: float, v1: float, alpha: float, out: np.ndarray) -> None:
    """``Pose2::LogmapDerivative`` at the log ``(v0, v1, alpha)``, GTSAM's formula (and its
    rounding: the same Jacobian gives the same Levenberg-Marquardt path)."""
    out[:] = 0.0
    out[0, 0] = out[1, 1] = out[2, 2] = 1.0
    if abs(alpha) > 1e-5:
        inverse = 1.0 / alpha
        half_cot = 0.5 * math.sin(alpha) / (1.0 - math.cos(alpha))
        out[0, 0] = out[1, 1] = alpha * half_cot
        out[0, 1], out[1, 0] = -0.5 * alpha, 0.5 * alpha
        out[0, 2] = v0 * inverse - v0 * half_cot + 0.5 * v1
        out[1, 2] = v1 * inverse - 0.5 * v0 - v1 * half_cot
    else:
        out[0, 2], out[1, 2] = 0.5 * v1, -0.5 * v0


@njit(cache=True)
def pose2_factors(x: np.ndarray, start_a: np.ndarray, start_b: np.ndarray, measured: np.ndarray,
                  inv_sigma: np.ndarray, columns: np.ndarray, hessian: np.ndarray, gradient: np.ndarray) -> float:
    """GTSAM's ``PriorFactorPose2`` (``start_a`` -1: the prior is on the pose at ``start_b``) and
    ``BetweenFactorPose2`` (a to b) with diagonal noise, at the flat coordinates ``x``
    (``fg_rfid.dense_lm.FlatValues``): their error, and, unless ``hessian`` is empty, ``J'J``
    and ``-J'r`` added at ``columns`` (a's three then b's, a's -1 for a prior). The residual is
    ``Logmap(measured^-1 h)``, ``h = a^-1 b`` (the pose itself for a prior), with GTSAM's
    Jacobians: ``LogmapDerivative`` times ``-Ad(h^-1)`` for a and the identity for b."""
    total = 0.0
    want = hessian.shape[0] > 0
    local = np.empty((3, 3))
    jac = np.zeros((3, 6))
    for f in range(start_b.size):
        b = start_b[f]
        bx, by, bt = x[b], x[b + 1], x[b + 2]
        cb, sb = math.cos(bt), math.sin(bt)
        if start_a[f] >= 0:
            a = start_a[f]
            ca, sa = math.cos(x[a + 2]), math.sin(x[a + 2])
            dx, dy = bx - x[a], by - x[a + 1]
            hx, hy = ca * dx + sa * dy, -sa * dx + ca * dy
            hc, hs = ca * cb + sa * sb, ca * sb - sa * cb
        else:
            hx, hy, hc, hs = bx, by, cb, sb
        mc, ms = math.cos(measured[f, 2]), math.sin(measured[f, 2])
        dx, dy = hx - measured[f, 0], hy - measured[f, 1]
        v0, v1, v2 = pose2_logmap(mc * dx + ms * dy, -ms * dx + mc * dy, mc * hc + ms * hs, mc * hs - ms * hc)
        r0, r1, r2 = v0 * inv_sigma[f, 0], v1 * inv_sigma[f, 1], v2 * inv_sigma[f, 2]
        total += 0.5 * (r0 * r0 + r1 * r1 + r2 * r2)
        if not want:
            continue
        _pose2_logmap_derivative(v0, v1, v2, local)
        jac[:, :] = 0.0
        for i in range(3):
            for j in range(3):
                jac[i, 3 + j] = local[i, j] * inv_sigma[f, i]
        n = 3
        if start_a[f] >= 0:
            n = 6
            # Ad(h^-1) of h^-1 = (-R' t, -theta): [[c, s, y'], [-s, c, -x'], [0, 0, 1]].
            ix, iy = -(hc * hx + hs * hy), -(-hs * hx + hc * hy)
            ad = np.array([[hc, hs, iy], [-hs, hc, -ix], [0.0, 0.0, 1.0]])
            for i in range(3):
                for j in range(3):
                    acc = 0.0
                    for k in range(3):
                        acc -= local[i, k] * ad[k, j]
                    jac[i, j] = acc * inv_sigma[f, i]
        r = (r0, r1, r2)
        first = 0 if n == 6 else 3
        for p in range(first, 6):
            cp = columns[f, p]
            gp = 0.0
            for i in range(3):
                gp += jac[i, p] * r[i]
            gradient[cp] -= gp
            for q in range(first, 6):
                hq = 0.0
                for i in range(3):
                    hq += jac[i, p] * jac[i, q]
                hessian[cp, columns[f, q]] += hq
    return total


# -- Single-scan least squares (fg_rfid.handheld.scan_ls) -----------------------------------


@njit(cache=True)
def scan_grid_cost(x: np.ndarray, y: np.ndarray, phase: np.ndarray, wavenumber: np.ndarray, px: np.ndarray,
                   py: np.ndarray, run: np.ndarray, n_runs: int) -> np.ndarray:
    """``scan_ls.pairwise_cost`` of the residuals ``phase - k |T - P|`` at every candidate
    target ``(x[c], y[c])``, reads in runs ``0 .. n_runs - 1``, without the (cells, reads)
    arrays: per run ``N sum (e - mean e)^2``."""
    n = phase.size
    counts = np.zeros(n_runs)
    for i in range(n):
        counts[run[i]] += 1.0
    out = np.empty(x.size)
    e = np.empty(n)
    sums = np.empty(n_runs)
    for c in range(x.size):
        sums[:] = 0.0
        for i in range(n):
            e[i] = phase[i] - wavenumber[i] * math.sqrt((x[c] - px[i]) ** 2 + (y[c] - py[i]) ** 2)
            sums[run[i]] += e[i]
        total = 0.0
        for i in range(n):
            centred = e[i] - sums[run[i]] / counts[run[i]]
            total += centred * centred * counts[run[i]]
        out[c] = total
    return out


@njit(cache=True)
def _scan_cost_terms(x: float, y: float, phase: np.ndarray, wavenumber: np.ndarray, px: np.ndarray, py: np.ndarray,
                     run: np.ndarray, counts: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """Cost (11) of ``scan_ls`` at the target ``(x, y)`` with its gradient and exact Hessian:
    ``f = sum_i N_run (e_i - mean_run e)^2``, ``e_i = phi_i - k_i d_i``, ``d e_i / d T = -k_i u_i``
    and ``d2 e_i / d T2 = -k_i (I - u_i u_i') / d_i`` (``u_i`` the unit vector from the device
    to T; the range floored as the model does, ``d^2 + 1e-12``)."""
    n, n_runs = phase.size, counts.size
    terms = np.zeros((n, 6))
    sums = np.zeros((n_runs, 6))
    for i in range(n):
        dx, dy = x - px[i], y - py[i]
        d = math.sqrt(dx * dx + dy * dy + 1e-12)
        ux, uy = dx / d, dy / d
        k = wavenumber[i]
        terms[i, 0] = phase[i] - k * d
        terms[i, 1], terms[i, 2] = -k * ux, -k * uy
        terms[i, 3], terms[i, 4], terms[i, 5] = -k * (1.0 - ux * ux) / d, k * ux * uy / d, -k * (1.0 - uy * uy) / d
        for j in range(6):
            sums[run[i], j] += terms[i, j]
    f = g0 = g1 = h00 = h01 = h11 = 0.0
    for i in range(n):
        c, m = counts[run[i]], run[i]
        e, e0, e1 = terms[i, 0] - sums[m, 0] / c, terms[i, 1] - sums[m, 1] / c, terms[i, 2] - sums[m, 2] / c
        e00, e01, e11 = terms[i, 3] - sums[m, 3] / c, terms[i, 4] - sums[m, 4] / c, terms[i, 5] - sums[m, 5] / c
        f += c * e * e
        g0 += 2.0 * c * e * e0
        g1 += 2.0 * c * e * e1
        h00 += 2.0 * c * (e0 * e0 + e * e00)
        h01 += 2.0 * c * (e0 * e1 + e * e01)
        h11 += 2.0 * c * (e1 * e1 + e * e11)
    return f, g0, g1, h00, h01, h11


@njit(cache=True)
def scan_fit(x: float, y: float, phase: np.ndarray, wavenumber: np.ndarray, px: np.ndarray, py: np.ndarray,
             run: np.ndarray, n_runs: int, lower: np.ndarray, upper: np.ndarray) -> tuple[float, float]:
    """The local minimum of cost (11) (:func:`_scan_cost_terms`) from ``(x, y)`` in the box
    ``lower <= T <= upper``: damped Newton steps on the exact Hessian (Levenberg's damping,
    raised until the damped Hessian is positive definite and the step lowers the cost), a
    coordinate held at a bound while the gradient pushes it out. Stops when a step no longer
    moves the target (1e-12 m) or lowers the cost (1e-15 of it)."""
    counts = np.zeros(n_runs)
    for i in range(run.size):
        counts[run[i]] += 1.0
    for j in range(n_runs):
        counts[j] = max(counts[j], 1.0)
    t = np.array([min(max(x, lower[0]), upper[0]), min(max(y, lower[1]), upper[1])])
    f, g0, g1, h00, h01, h11 = _scan_cost_terms(t[0], t[1], phase, wavenumber, px, py, run, counts)
    lam = 1e-6
    for _ in range(200):
        g = np.array([g0, g1])
        free = np.ones(2, dtype=np.bool_)
        for j in range(2):
            if (t[j] <= lower[j] and g[j] > 0.0) or (t[j] >= upper[j] and g[j] < 0.0):
                free[j] = False
        if not free[0] and not free[1]:
            break
        scale = max(abs(h00), abs(h11), 1e-12)
        moved = False
        while lam < 1e12:
            a = (h00 + lam * scale) if free[0] else 1.0
            d = (h11 + lam * scale) if free[1] else 1.0
            b = h01 if free[0] and free[1] else 0.0
            det = a * d - b * b
            if a <= 0.0 or det <= 0.0:
                lam *= 10.0
                continue
            s0 = -(d * g0 - b * g1) / det if free[0] else 0.0
            s1 = -(a * g1 - b * g0) / det if free[1] else 0.0
            trial = np.array([min(max(t[0] + s0, lower[0]), upper[0]), min(max(t[1] + s1, lower[1]), upper[1])])
            terms = _scan_cost_terms(trial[0], trial[1], phase, wavenumber, px, py, run, counts)
            if terms[0] < f:
                step = math.hypot(trial[0] - t[0], trial[1] - t[1])
                decrease = f - terms[0]
                t = trial
                f, g0, g1, h00, h01, h11 = terms
                lam = max(lam / 10.0, 1e-12)
                moved = step > 1e-12 and decrease > 1e-15 * f
                break
            lam *= 10.0
        if not moved:
            break
    return t[0], t[1]

@njit(cache=True)
def track_unwrap(t_s: np.ndarray, wrapped: np.ndarray, wrap_rad: float, model_aided: bool, phase_sigma_rad: float,
                 split_score: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The loop of ``fg_rfid.handheld.factor_graph.track_unwrap`` (documented there)."""
    n = wrapped.size
    out = np.empty(n)
    starts = np.zeros(n, dtype=np.bool_)
    score = 0.0
    if n == 0:
        return out, starts, score
    # White-acceleration process noise: a phase acceleration of ~100 rad/s^2 (raw) or ~50
    # (residual of a model) sustained over a few tenths of a second.
    q = 1000.0 if model_aided else 4000.0
    r = phase_sigma_rad**2
    ambiguous = wrap_rad / 6.0
    x0, x1 = float(wrapped[0]), 0.0
    p11_start = 100.0 if model_aided else 400.0
    p00, p01, p11 = r, 0.0, p11_start
    out[0] = x0
    for i in range(1, n):
        dt = float(t_s[i] - t_s[i - 1])
        # x = F x,  P = F P F' + Q
        x0 += dt * x1
        p00, p01 = p00 + 2.0 * dt * p01 + dt * dt * p11 + q * dt**3 / 3.0, p01 + dt * p11 + q * dt**2 / 2.0
        p11 += q * dt
        y = float(wrapped[i])
        cand = y + wrap_rad * round((x0 - y) / wrap_rad)
        s = p00 + r
        # Too uncertain a prediction, or a read far from it (the nearest wrap may be the wrong
        # one): the wrap cannot be told, so the read starts a new run.
        if math.sqrt(s) > ambiguous or abs(cand - x0) > 1.5 * ambiguous:
            # A new run: its phase is this read; its rate starts from the last estimate, as
            # uncertain as at a run's start.
            starts[i] = True
            score += split_score
            x0, p00, p01, p11 = y, r, 0.0, p11_start
            out[i] = y
            continue
        # K = P H' / S,  x += K (z - H x),  P -= K H P
        k0, k1 = p00 / s, p01 / s
        innovation = cand - x0
        score += innovation * innovation / s
        x0 += k0 * innovation
        x1 += k1 * innovation
        p00, p01, p11 = p00 - k0 * p00, p01 - k0 * p01, p11 - k1 * p01
        out[i] = cand
    return out, starts, score


@njit(cache=True)
def local_quadratic(q: np.ndarray, ts: np.ndarray, ys: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Local quadratic regression of ``ys(ts)`` at ``q`` with a Gaussian kernel of width ``h``
    cut at 4 ``h`` (``ts`` increasing): the fitted values and the norms of the equivalent
    kernels (the fit's noise gain). Used by ``fg_rfid.handheld.factor_graph.YawTrack.fit``."""
    nq = q.size
    fitted = np.empty(nq)
    norm = np.empty(nq)
    m = np.empty((3, 3))
    for i in range(nq):
        lo = np.searchsorted(ts, q[i] - 4.0 * h, side="left")
        hi = np.searchsorted(ts, q[i] + 4.0 * h, side="right")
        s0 = s1 = s2 = s3 = s4 = b0 = b1 = b2 = 0.0
        for j in range(lo, hi):
            u = (ts[j] - q[i]) / h
            u2 = u * u
            if u2 >= 16.0:
                continue
            w = math.exp(-0.5 * u2)
            s0 += w
            s1 += w * u
            s2 += w * u2
            s3 += w * u2 * u
            s4 += w * u2 * u2
            b0 += w * ys[j]
            b1 += w * u * ys[j]
            b2 += w * u2 * ys[j]
        m[0, 0], m[0, 1], m[0, 2] = s0 + 1e-9, s1, s2
        m[1, 0], m[1, 1], m[1, 2] = s1, s2 + 1e-9, s3
        m[2, 0], m[2, 1], m[2, 2] = s2, s3, s4 + 1e-9
        inv = np.linalg.inv(m)
        fitted[i] = inv[0, 0] * b0 + inv[0, 1] * b1 + inv[0, 2] * b2
        # The equivalent kernel l_j = w_j (row 0 of M^-1) . [1, u_j, u_j^2].
        acc = 0.0
        for j in range(lo, hi):
            u = (ts[j] - q[i]) / h
            u2 = u * u
            if u2 >= 16.0:
                continue
            ell = math.exp(-0.5 * u2) * (inv[0, 0] + inv[0, 1] * u + inv[0, 2] * u2)
            acc += ell * ell
        norm[i] = math.sqrt(acc)
    return fitted, norm


# -- Fixed antennas (fg_rfid.fixed.factor_graph) ---------------------------------------------
#
# The fixed-antenna tracker linearises one interval's factor (a dozen reads, a few dwells) in
# every iSAM2 update, measures every interval's dwells, and solves windows of 50-80 variables
# some ten times per sharp turn: small problems, where numpy's and GTSAM's per-call overheads
# are most of the cost. The model and its Jacobians are documented in ``fg_rfid/factors/interval.py``.

#: Rows of a fixed-antenna interval, by kind: a read's phase, a dwell's radial velocity, a pair link.
READ, DWELL, LINK = 0, 1, 2


@njit(cache=True)
def interval_rows(
    x: np.ndarray, kind: np.ndarray, alpha: np.ndarray, antenna: np.ndarray, plane_sq: np.ndarray,
    kappa: np.ndarray, measured: np.ndarray, sigma: np.ndarray, state_cols: np.ndarray, offset_cols: np.ndarray,
    wrap: float, min_range: float, loss: int, threshold: float,
    jac: np.ndarray, hessian: np.ndarray, gradient: np.ndarray,
) -> np.ndarray:
    """Whitened rows of fixed-antenna intervals (``fg_rfid.factors.IntervalRows``) at ``x``.

    Each row reads its variables out of ``x``: ``state_cols`` (rows, 4) the first columns of
    ``p_a, p_b, v_a, v_b``, ``offset_cols`` (rows, 2) its offset (a read) or the link's two.
    ``measured`` is the phase of a read, the radial velocity of a dwell, the target of a link.
    Rows are whitened by ``sigma``, the read and link rows with the IRLS weights of the robust
    ``loss`` (``fg_rfid.factors.IntervalFactor``). With ``jac`` of shape (rows, x.size) (zeros
    on entry) their Jacobian is written into it; with ``hessian`` of shape (x.size, x.size)
    and ``gradient`` (x.size), ``J'J`` and ``-J'r`` are added to them (a dense solver's normal
    equations). With ``sigma`` empty and ``loss`` GAUSSIAN the raw residuals and Jacobian come
    out. The model is documented in ``fg_rfid/factors/interval.py`` (``interval_phase_residual``,
    ``radial_velocity_residual``, ``pair_link_residual``).
    """
    rows = kind.size
    dim = antenna.shape[1]
    out = np.empty(rows)
    fill = jac.shape[0] == rows
    accumulate = hessian.shape[0] == x.size
    half = 0.5 * wrap
    u = np.empty(3)
    g = np.empty(3)
    cols = np.empty(14, dtype=np.int64)
    vals = np.empty(14)
    for i in range(rows):
        t = kind[i]
        c_pa, c_pb, c_va, c_vb = state_cols[i, 0], state_cols[i, 1], state_cols[i, 2], state_cols[i, 3]
        a = alpha[i]
        b = 1.0 - a
        if t == LINK:
            r = measured[i] - x[offset_cols[i, 0]] + x[offset_cols[i, 1]]
            r = (r + half) % wrap - half
        else:
            sq = 0.0
            for j in range(dim):
                u[j] = b * x[c_pa + j] + a * x[c_pb + j] - antenna[i, j]
                sq += u[j] * u[j]
            d = max(math.sqrt(sq + plane_sq[i]), min_range)
            if t == READ:
                # r = wrap(phi - kappa d - c), dr/dp(t) = -kappa u / d
                r = measured[i] - kappa[i] * d - x[offset_cols[i, 0]]
                r = (r + half) % wrap - half
                scale = -kappa[i] / d
                for j in range(dim):
                    g[j] = scale * u[j]
            else:
                # r = rate - u . v, dr/dp(t) = -(v - (u . v) u) / d, dr/dv(t) = -u
                radial = 0.0
                for j in range(dim):
                    u[j] /= d
                    radial += u[j] * (b * x[c_va + j] + a * x[c_vb + j])
                r = measured[i] - radial
                for j in range(dim):
                    g[j] = -((b * x[c_va + j] + a * x[c_vb + j]) - radial * u[j]) / d
        sigma_i = sigma[i] if sigma.size else 1.0
        e = r / sigma_i
        if t == DWELL or loss == GAUSSIAN:
            out[i] = e
            s = 1.0 / sigma_i
        else:
            if loss == HUBER:
                w = min(1.0, threshold / max(abs(e), 1e-300))
            else:
                w = 1.0 / (1.0 + (e / threshold) ** 2)
            root = math.sqrt(w)
            out[i] = root * e
            s = root / sigma_i
        if not (fill or accumulate):
            continue
        m = 0
        if t == LINK:
            cols[0], vals[0] = offset_cols[i, 0], -s
            cols[1], vals[1] = offset_cols[i, 1], s
            m = 2
        else:
            for j in range(dim):
                cols[m], vals[m] = c_pa + j, b * g[j] * s
                cols[m + 1], vals[m + 1] = c_pb + j, a * g[j] * s
                m += 2
            if t == READ:
                cols[m], vals[m] = offset_cols[i, 0], -s
                m += 1
            else:
                for j in range(dim):
                    cols[m], vals[m] = c_va + j, -b * u[j] * s
                    cols[m + 1], vals[m + 1] = c_vb + j, -a * u[j] * s
                    m += 2
        if fill:
            for q in range(m):
                jac[i, cols[q]] += vals[q]
        if accumulate:
            for q in range(m):
                gradient[cols[q]] -= vals[q] * out[i]
                for q2 in range(m):
                    hessian[cols[q], cols[q2]] += vals[q] * vals[q2]
    return out


@njit(cache=True)
def _numpy_sum(values: np.ndarray, start: int, end: int) -> float:
    """``np.add.reduce(values[start:end])`` to the last bit: the first value plus numpy's
    pairwise sum of the rest (eight accumulators from eight terms on)."""
    total = values[start]
    n = end - start - 1
    first = start + 1
    if n < 8:
        rest = 0.0
        for i in range(first, end):
            rest += values[i]
        return total + rest
    r = values[first : first + 8].copy()
    i = 8
    while i < n - n % 8:
        for j in range(8):
            r[j] += values[first + i + j]
        i += 8
    rest = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < n:
        rest += values[first + i]
        i += 1
    return total + rest


@njit(cache=True)
def reader_dwells(
    t_ns: np.ndarray, port: np.ndarray, freq: np.ndarray, phase: np.ndarray, alpha: np.ndarray, kappa: np.ndarray,
    wrap: float, gap_ns: float, min_reads: int, min_s: float, sigma_scale: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The radial velocity of every reader dwell of an interval's reads (in time order): the
    loop of ``measure_dwells`` in ``fg_rfid.fixed.factor_graph.intervals`` (documented there).

    Returns:
        For each dwell of at least ``min_reads`` reads over ``min_s``: the index of its first
        read, its mean ``alpha``, its phase slope over ``kappa`` (m/s) and that slope's standard
        deviation for a phase noise of ``sigma_scale``, ``sigma_scale / (kappa sqrt(sum (t -
        t_mean)^2))``.
    """
    n = t_ns.size
    # the reads by antenna, in time order within each: a stable insertion sort (an interval has a
    # few dozen reads; np.argsort's stable sort costs numba seconds of compilation)
    order = np.arange(n)
    for i in range(1, n):
        j, this = i, order[i]
        while j > 0 and port[order[j - 1]] > port[this]:
            order[j] = order[j - 1]
            j -= 1
        order[j] = this
    half = 0.5 * wrap
    t = np.empty(n)
    unwrapped = np.empty(n)
    a = np.empty(n)
    deviation = np.empty(n)
    first = np.empty(n, dtype=np.int64)
    alpha_mean = np.empty(n)
    rate = np.empty(n)
    sigma = np.empty(n)
    found = 0
    total = 0.0  # the unwrapping's running correction, over all reads as np.cumsum has it
    start = 0
    total_start = 0.0
    for i in range(n + 1):
        if i > 0 and i < n:
            prev, this = order[i - 1], order[i]
            new = port[this] != port[prev] or t_ns[this] - t_ns[prev] > gap_ns or freq[this] != freq[prev]
            if not new:
                step = phase[this] - phase[prev]
                if abs(step) >= half:
                    wrapped = (step + half) % wrap - half
                    if wrapped == -half and step > 0:
                        wrapped = half
                    total += wrapped - step
        else:
            new = True
        if i > 0 and new:
            # the dwell order[start:i]
            size = i - start
            head = order[start]
            if size >= min_reads and (t_ns[order[i - 1]] - t_ns[head]) * 1e-9 >= min_s:
                for j in range(start, i):
                    t[j] = (t_ns[order[j]] - t_ns[head]) * 1e-9
                    a[j] = alpha[order[j]]
                t_mean = _numpy_sum(t, start, i) / size
                phase_mean = _numpy_sum(unwrapped, start, i) / size
                for j in range(start, i):
                    deviation[j] = t[j] - t_mean
                    t[j] = deviation[j] ** 2
                    unwrapped[j] = deviation[j] * (unwrapped[j] - phase_mean)
                first[found] = head
                alpha_mean[found] = _numpy_sum(a, start, i) / size
                spread = _numpy_sum(t, start, i)
                rate[found] = (_numpy_sum(unwrapped, start, i) / spread) / kappa[head]
                sigma[found] = sigma_scale / (kappa[head] * math.sqrt(spread))
                found += 1
            start = i
            total_start = total
        if i < n:
            unwrapped[i] = (phase[order[i]] + total) - total_start
    return first[:found], alpha_mean[:found], rate[:found], sigma[:found]


@njit(cache=True)
def _cholesky_into(matrix: np.ndarray, lower: np.ndarray) -> bool:
    """Writes the lower Cholesky factor of the small symmetric ``matrix`` into ``lower`` (zeros
    above the diagonal); ``False`` when ``matrix`` is not positive definite (a few loops:
    LAPACK's wrappers cost numba seconds of compilation for a 10 x 10 system)."""
    n = matrix.shape[0]
    for j in range(n):
        d = matrix[j, j]
        for k in range(j):
            d -= lower[j, k] * lower[j, k]
        if d <= 0.0:
            return False
        lower[j, j] = math.sqrt(d)
        for i in range(j + 1, n):
            s = matrix[i, j]
            for k in range(j):
                s -= lower[i, k] * lower[j, k]
            lower[i, j] = s / lower[j, j]
    return True


@njit(cache=True)
def _spd_solve(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``matrix^-1 rhs`` for a small symmetric positive definite ``matrix``, by Cholesky (NaN
    when it is not positive definite)."""
    n = rhs.size
    lower = np.zeros((n, n))
    if not _cholesky_into(matrix, lower):
        return np.full(n, np.nan)
    return _cholesky_solve(lower, rhs)


@njit(cache=True)
def _cholesky_solve(lower: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``(L L')^-1 rhs`` for a lower Cholesky factor ``L``: the two triangular solves."""
    n = rhs.size
    out = np.empty(n)
    for i in range(n):
        s = rhs[i]
        for k in range(i):
            s -= lower[i, k] * out[k]
        out[i] = s / lower[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= lower[k, i] * out[k]
        out[i] = s / lower[i, i]
    return out


@njit(cache=True)
def turned_velocity(
    p: np.ndarray, plane_z: float, v: np.ndarray, t_state: float, dt_ns: float,
    xyz_a: np.ndarray, rate_a: np.ndarray, sigma_a: np.ndarray, alpha_a: np.ndarray, t_a: float,
    xyz_b: np.ndarray, rate_b: np.ndarray, sigma_b: np.ndarray, alpha_b: np.ndarray, t_b: float,
    prior_sigma: float, relevance_rate: float, max_speed: float,
) -> np.ndarray:
    """The Kalman update of ``fg_rfid.fixed.factor_graph.seeding.turned_velocity``
    (documented there) for a tag at ``p`` (in the plane ``plane_z`` when 2-D), from the dwells
    of two intervals starting at ``t_a``, ``t_b`` (ns; a dwell at ``alpha`` is at ``t + alpha
    dt_ns``): ``v + P U' (U P U' + R)^-1 (rate - U v)``, ``P = prior_sigma^2 I``, ``R`` the
    dwells' variances grown by ``relevance_rate`` times their distance in time from the state
    at ``t_state``; ``v`` itself if the update is faster than ``max_speed``."""
    m_a = rate_a.size
    m, dim = m_a + rate_b.size, v.size
    tag = np.empty(3)
    tag[0], tag[1] = p[0], p[1]
    tag[2] = p[2] if p.size == 3 else plane_z
    u = np.empty((m, dim))
    innovation = np.empty((m, m))
    residual = np.empty(m)
    variance = np.empty(m)
    for i in range(m):
        first = i < m_a
        j = i if first else i - m_a
        xyz = xyz_a[j] if first else xyz_b[j]
        away_s = (((t_a + alpha_a[j] * dt_ns) if first else (t_b + alpha_b[j] * dt_ns)) - t_state) * 1e-9
        variance[i] = (sigma_a[j] if first else sigma_b[j]) ** 2 + (relevance_rate * away_s) ** 2
        sq = 0.0
        for c in range(3):
            sq += (tag[c] - xyz[c]) ** 2
        norm = math.sqrt(sq)
        radial = 0.0
        for c in range(dim):
            u[i, c] = (tag[c] - xyz[c]) / norm
            radial += u[i, c] * v[c]
        residual[i] = (rate_a[j] if first else rate_b[j]) - radial
    p_var = prior_sigma**2
    for i in range(m):
        for k in range(m):
            dot = 0.0
            for c in range(dim):
                dot += p_var * u[i, c] * u[k, c]
            innovation[i, k] = dot
        innovation[i, i] += variance[i]
    gain = _spd_solve(innovation, residual)
    turned = np.empty(dim)
    speed = 0.0
    for c in range(dim):
        change = 0.0
        for i in range(m):
            change += p_var * u[i, c] * gain[i]
        turned[c] = v[c] + change
        speed += turned[c] * turned[c]
    return turned if speed <= max_speed**2 else v.copy()


@njit(cache=True)
def _window_error(x: np.ndarray, a: np.ndarray, c: np.ndarray, h_linear: np.ndarray, kind: np.ndarray,
                  alpha: np.ndarray, antenna: np.ndarray, plane_sq: np.ndarray, kappa: np.ndarray,
                  measured: np.ndarray, sigma: np.ndarray, states: np.ndarray, offsets: np.ndarray, wrap: float,
                  min_range: float, loss: int, threshold: float, hessian: np.ndarray, gradient: np.ndarray) -> float:
    """Half the squared whitened residuals of a window at ``x`` (see ``window_lm``); with
    ``hessian`` and ``gradient`` of the right sizes, its ``J'J`` and ``-J'r`` written into them
    (``h_linear = A'A``)."""
    linear = a @ x - c
    total = linear @ linear
    if hessian.shape[0] == x.size:
        hessian[:] = h_linear
        gradient[:] = -(a.T @ linear)
    r = interval_rows(x, kind, alpha, antenna, plane_sq, kappa, measured, sigma, states, offsets, wrap, min_range,
                      loss, threshold, np.zeros((0, 0)), hessian, gradient)
    return 0.5 * (total + r @ r)


@njit(cache=True)
def window_lm(
    x0: np.ndarray, a: np.ndarray, c: np.ndarray, kind: np.ndarray, alpha: np.ndarray, antenna: np.ndarray,
    plane_sq: np.ndarray, kappa: np.ndarray, measured: np.ndarray, sigma: np.ndarray, states: np.ndarray,
    offsets: np.ndarray, wrap: float, min_range: float, loss: int, threshold: float, max_iterations: int,
    relative_tol: float, absolute_tol: float, lambda_initial: float, lambda_factor: float, lambda_max: float,
    min_fidelity: float,
) -> tuple[np.ndarray, float]:
    """Levenberg-Marquardt with GTSAM's rule (``fg_rfid.levenberg_marquardt.GTSAM``, which takes
    every decision) on a window's linear rows ``A x - c`` and interval rows (``interval_rows``):
    the solution and its error."""
    n = x0.size
    none2, none1 = np.zeros((0, 0)), np.zeros(0)
    hessian = np.empty((n, n))
    gradient = np.empty(n)
    x = x0.copy()
    h_linear = a.T @ a
    error = _window_error(x, a, c, h_linear, kind, alpha, antenna, plane_sq, kappa, measured, sigma, states, offsets, wrap,
                          min_range, loss, threshold, none2, none1)
    lam = lambda_initial
    iterations = 0
    while error > 0.0:
        before = error
        linear_error = _window_error(x, a, c, h_linear, kind, alpha, antenna, plane_sq, kappa, measured, sigma, states,
                                     offsets, wrap, min_range, loss, threshold, hessian, gradient)
        iterations += 1
        accepted = False
        predicted = 0.0
        while not lm.exhausted(lm.GTSAM, lam, lambda_max):
            verdict = lm.REJECT
            solved = True
            try:
                lower = np.linalg.cholesky(lm.damped(hessian, lam, lm.GTSAM))
            except Exception:  # not positive definite: GTSAM's indeterminate system
                solved = False
            if solved:
                # (H + lambda I) step = g by the two triangular solves
                step = _cholesky_solve(lower, gradient)
                # the decrease of the linearised cost (GTSAM's GaussianFactorGraph::deltaError)
                predicted = gradient @ step - 0.5 * (step @ (hessian @ step))
                verdict = lm.screen(lm.GTSAM, predicted, absolute_tol)
                if verdict == lm.TRY:
                    trial = x + step
                    trial_error = _window_error(trial, a, c, h_linear, kind, alpha, antenna, plane_sq, kappa, measured,
                                                sigma, states, offsets, wrap, min_range, loss, threshold, none2, none1)
                    verdict = lm.judge(lm.GTSAM, error, trial_error, predicted, linear_error, relative_tol, min_fidelity)
                    if verdict == lm.ACCEPT:
                        x, error, accepted = trial, trial_error, True
            if verdict == lm.STOP:
                break
            lam = lm.next_damping(lam, verdict, lambda_factor, 0.0)
            if accepted:
                break
        if lm.converged(lm.GTSAM, before, error, predicted, accepted, iterations, max_iterations, relative_tol,
                        absolute_tol):
            break
    return x, error


@njit(cache=True)
def _couple_cost(x0: float, y0: float, vx: float, vy: float, plane_z: float, t_a: np.ndarray, t_b: np.ndarray,
                 a_xyz: np.ndarray, b_xyz: np.ndarray, kappa: np.ndarray, measured: np.ndarray, harmonic: float,
                 bound: float) -> float:
    """One straight track's misfit to the couples (:func:`couple_best`), summed until it exceeds
    ``bound`` (then a partial sum above it: every term is at least 0)."""
    total = 0.0
    for c in range(t_a.size):
        ax = x0 + vx * t_a[c] - a_xyz[c, 0]
        ay = y0 + vy * t_a[c] - a_xyz[c, 1]
        az = plane_z - a_xyz[c, 2]
        bx = x0 + vx * t_b[c] - b_xyz[c, 0]
        by = y0 + vy * t_b[c] - b_xyz[c, 1]
        bz = plane_z - b_xyz[c, 2]
        dd = math.sqrt(ax * ax + ay * ay + az * az) - math.sqrt(bx * bx + by * by + bz * bz)
        total += 1.0 - math.cos(harmonic * (measured[c] - kappa[c] * dd))
        if total > bound:
            break
    return total


@njit(cache=True)
def _best_velocity(x0: float, y0: float, velocities: np.ndarray, hint: int, bound: float, plane_z: float,
                   t_a: np.ndarray, t_b: np.ndarray, a_xyz: np.ndarray, b_xyz: np.ndarray, kappa: np.ndarray,
                   measured: np.ndarray, harmonic: float) -> tuple[int, float]:
    """The best velocity at one point (:func:`couple_best`) and its misfit, among those at most
    ``bound`` (else some velocity and a misfit above ``bound``); ``hint`` is tried first."""
    best = _couple_cost(x0, y0, velocities[hint, 0], velocities[hint, 1], plane_z, t_a, t_b, a_xyz, b_xyz,
                        kappa, measured, harmonic, bound)
    chosen = hint
    for v in range(velocities.shape[0]):
        if v == hint:
            continue
        total = _couple_cost(x0, y0, velocities[v, 0], velocities[v, 1], plane_z, t_a, t_b, a_xyz, b_xyz,
                             kappa, measured, harmonic, min(best, bound))
        if total < best or (total == best and v < chosen):
            best, chosen = total, v
    return chosen, best


@njit(cache=True)
def couple_best(
    grid: np.ndarray, velocities: np.ndarray, plane_z: float, t_a: np.ndarray, t_b: np.ndarray,
    a_xyz: np.ndarray, b_xyz: np.ndarray, kappa: np.ndarray, measured: np.ndarray, harmonic: float,
    witnesses: np.ndarray, keep: int,
) -> tuple[np.ndarray, np.ndarray]:
    """The misfit of straight-line tracks to pair couples, minimised over the velocities at each
    grid point: the loop of ``fg_rfid.fixed.factor_graph.seeding.couple_hypotheses`` (documented
    there), which keeps the ``keep`` best points at least a separation ``s`` apart.

    The misfit of the track through ``grid[g]`` at time 0 with velocity ``velocities[v]`` is
    ``sum_c 1 - cos(harmonic * (measured_c - kappa_c (d_a - d_b)))``, ``d_a`` the range of
    ``a_xyz[c]`` at ``t_a[c]`` and ``d_b`` that of ``b_xyz[c]`` at ``t_b[c]``. Every term is
    at least 0, so a sum is abandoned once it exceeds a bound: the best so far at that point
    (which starts from the neighbouring point's best velocity), and ``T``, the ``keep``-th
    lowest misfit of the ``witnesses``, grid points at least ``2 s`` apart. No point above
    ``T`` is kept: each witness is kept or lies within ``s`` of a kept point no worse than it,
    a different one for each witness (two witnesses within ``s`` of one point would be closer
    than ``2 s``), so ``keep`` points at most ``T`` are kept before any point above it is
    reached.

    Returns:
        ``(best_v, cost)``: per grid point, the index of its best velocity and its misfit, exact
        where the misfit is at most ``T``; elsewhere a value above ``T``.
    """
    n_grid = grid.shape[0]
    best_v = np.zeros(n_grid, dtype=np.int64)
    cost = np.zeros(n_grid)
    bound = math.inf
    if witnesses.size >= keep:
        first = np.empty(witnesses.size)
        hint = 0
        for i in range(witnesses.size):
            g = witnesses[i]
            hint, first[i] = _best_velocity(grid[g, 0], grid[g, 1], velocities, hint, math.inf, plane_z, t_a, t_b,
                                            a_xyz, b_xyz, kappa, measured, harmonic)
        bound = np.sort(first)[keep - 1]
    hint = 0
    for g in range(n_grid):
        best_v[g], cost[g] = _best_velocity(grid[g, 0], grid[g, 1], velocities, hint, bound, plane_z, t_a, t_b,
                                            a_xyz, b_xyz, kappa, measured, harmonic)
        if cost[g] <= bound:
            hint = best_v[g]
    return best_v, cost


@njit(cache=True)
def arrow_factor(fixed: np.ndarray, rows: np.ndarray, order: np.ndarray, n_band: int, first: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """Cholesky factorisation of a symmetric matrix ``hessian = fixed + rows`` (read where the
    factorisation needs it, never summed whole; ``rows`` is zeroed where read, both halves, so
    that a scratch matrix written only there comes back clean) whose first ``n_band`` variables (in
    ``order``) form a band and whose others (the border) couple with anything: a track's
    states in time order and its runs' offsets (``fg_rfid.fixed.factor_graph.sliding``).

    With ``P = hessian[order][:, order] = [[S, C], [C', O]]``: ``S = L L'`` (within the
    envelope ``first``: row ``i`` of ``S`` is zero left of column ``first[i]``), ``Y = L^-1 C``,
    ``O - Y'Y = M M'``. Costs ``n b^2 + n b m + n m^2`` for a band of ``n`` variables and
    bandwidth ``b`` and a border of ``m``, not ``n^3``; less, since a border column (a run's
    offset) is zero above the first state it couples with, and so is its column of ``Y``
    (forward substitution keeps leading zeros).

    Returns:
        ``(L, first, Y, M, start, ok)``: ``L[i, i - k]`` stored as ``L[i, k]`` for ``k <= b``
        (the band only), ``first`` the envelope made monotone, ``start[c]`` the first band row
        where column ``c`` of ``C`` (and of ``Y``) is not zero; ``ok`` is ``False`` when the
        matrix is not positive definite.
    """
    n = order.size
    m = n - n_band
    first = first.copy()
    # a row's envelope starts no later than the next row's: the fill stays inside it
    for i in range(n_band - 2, -1, -1):
        first[i] = min(first[i], first[i + 1])
    width = 1
    for i in range(n_band):
        width = max(width, i - first[i] + 1)
    lower = np.zeros((n_band, width))  # lower[i, i - j] = L[i, j]
    for j in range(n_band):
        for i in range(j, n_band):
            if first[i] > j:
                break
            s = fixed[order[i], order[j]] + rows[order[i], order[j]]
            rows[order[i], order[j]] = rows[order[j], order[i]] = 0.0
            for k in range(max(first[i], first[j]), j):
                s -= lower[i, i - k] * lower[j, j - k]
            if i == j:
                if s <= 0.0:
                    return lower, first, np.zeros((n_band, m)), np.zeros((m, m)), np.zeros(m, np.int64), False
                lower[j, 0] = math.sqrt(s)
            else:
                lower[i, i - j] = s / lower[j, 0]
    y = np.zeros((n_band, m))
    start = np.full(m, n_band, dtype=np.int64)
    for c in range(m):
        col = order[n_band + c]
        for i in range(n_band):
            s = fixed[order[i], col] + rows[order[i], col]
            rows[order[i], col] = rows[col, order[i]] = 0.0
            if start[c] == n_band:
                if s == 0.0:
                    continue
                start[c] = i
            for k in range(max(first[i], start[c]), i):
                s -= lower[i, i - k] * y[k, c]
            y[i, c] = s / lower[i, 0]
    border = np.empty((m, m))
    for a in range(m):
        for b in range(a + 1):
            s = fixed[order[n_band + a], order[n_band + b]] + rows[order[n_band + a], order[n_band + b]]
            rows[order[n_band + a], order[n_band + b]] = rows[order[n_band + b], order[n_band + a]] = 0.0
            for i in range(max(start[a], start[b]), n_band):
                s -= y[i, a] * y[i, b]
            border[a, b] = border[b, a] = s
    tail = np.zeros((m, m))
    ok = _cholesky_into(border, tail)
    return lower, first, y, tail, start, ok


@njit(cache=True)
def arrow_solve(lower: np.ndarray, first: np.ndarray, y: np.ndarray, tail: np.ndarray, start: np.ndarray,
                order: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``hessian^-1 rhs`` (rhs: (n, k)) from :func:`arrow_factor`'s factors, in the original order."""
    n_band, m, k = lower.shape[0], tail.shape[0], rhs.shape[1]
    n = n_band + m
    z = np.empty((n, k))
    for c in range(k):
        # forward: L z_s = r_s, then M z_o = r_o - Y' z_s
        for i in range(n_band):
            s = rhs[order[i], c]
            for q in range(first[i], i):
                s -= lower[i, i - q] * z[q, c]
            z[i, c] = s / lower[i, 0]
        for a in range(m):
            s = rhs[order[n_band + a], c]
            for i in range(start[a], n_band):
                s -= y[i, a] * z[i, c]
            for q in range(a):
                s -= tail[a, q] * z[n_band + q, c]
            z[n_band + a, c] = s / tail[a, a]
        # backward: M' x_o = z_o, then L' x_s = z_s - Y x_o
        for a in range(m - 1, -1, -1):
            s = z[n_band + a, c]
            for q in range(a + 1, m):
                s -= tail[q, a] * z[n_band + q, c]
            z[n_band + a, c] = s / tail[a, a]
        for i in range(n_band):
            s = 0.0
            for a in range(m):
                s += y[i, a] * z[n_band + a, c]
            z[i, c] -= s
        for i in range(n_band - 1, -1, -1):
            s = z[i, c]
            # column i of L below the diagonal: the rows whose envelope reaches i
            for q in range(i + 1, n_band):
                if first[q] > i:
                    break
                s -= lower[q, q - i] * z[q, c]
            z[i, c] = s / lower[i, 0]
    out = np.empty((n, k))
    for i in range(n):
        out[order[i]] = z[i]
    return out
