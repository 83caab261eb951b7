"""Compiled inner loops (numba) of the factors that run at every linearisation.

The handheld factor graph evaluates each SCAN's, TURN's and MOVE's phase factor some ten times
per update and hypothesis; in numpy each evaluation is some fifty array operations on a few
hundred reads, so its cost is numpy's per-call overhead, not arithmetic. One fused loop over
the reads does the same work in a few microseconds. The model and its Jacobian are documented
where they are used, in ``fg_rfid/factors.py`` (``arc_phase_residual``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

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
    entry), their Jacobian in the layout of ``fg_rfid.factors._ArcLayout``. ``wobble`` and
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
    height = target[2] if tdim == 3 else 0.0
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
        d = math.sqrt(dx * dx + dy * dy + height * height)
        k = wavenumber[i]
        r = phase[i] - k * d - offsets[run[i]]
        for j in range(n_wobble):
            r -= k * basis[i, j] * wobble[j]
        if wrap > 0.0:
            r = (r + 0.5 * wrap) % wrap - 0.5 * wrap
        # Robust whitening (fg_rfid.factors.robust_whiten): 0.5 out^2 = rho(r / sigma).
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
            jac[i, c_target + 2] = -scale * height * s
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
