"""A 2-D constant-velocity Kalman filter and its Rauch-Tung-Striebel smoother ([P2] IV-B)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


class ConstantVelocityKalman:
    """A 2-D constant-velocity Kalman filter, state ``x = [x, y, vx, vy]``.

    The process is white-noise acceleration with spectral density ``q = accel_sigma^2``
    (Bar-Shalom, "Estimation with Applications to Tracking and Navigation", 6.2.2); the
    measurement is the position, ``z = H x + v``, ``v ~ N(0, R)``.
    """

    H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])

    def __init__(self, position_sigma_m: float, accel_sigma_m_s2: float, initial_speed_sigma_m_s: float):
        self.R = np.eye(2) * position_sigma_m**2
        self.q = accel_sigma_m_s2**2
        self.initial_speed_sigma = initial_speed_sigma_m_s
        self.x = np.zeros(4)
        self.P = np.eye(4)

    def initialize(self, z: NDArray[np.float64]) -> None:
        """Starts at the first measured position, at rest, with a speed prior."""
        self.x = np.array([z[0], z[1], 0.0, 0.0])
        self.P = np.diag([self.R[0, 0], self.R[1, 1], self.initial_speed_sigma**2, self.initial_speed_sigma**2])

    @staticmethod
    def transition(dt: float) -> NDArray[np.float64]:
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        return F

    def process_noise(self, dt: float) -> NDArray[np.float64]:
        block = self.q * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
        Q = np.zeros((4, 4))
        Q[np.ix_([0, 2], [0, 2])] = block
        Q[np.ix_([1, 3], [1, 3])] = block
        return Q

    def predict(self, dt: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Propagates by ``dt`` seconds; returns the ``(F, Q)`` used."""
        F, Q = self.transition(dt), self.process_noise(dt)
        self.x = F @ self.x  # x = F x
        self.P = F @ self.P @ F.T + Q  # P = F P F' + Q
        return F, Q

    def update(self, z: NDArray[np.float64]) -> None:
        H, R = self.H, self.R
        y = z - H @ self.x  # y = z - H x
        S = H @ self.P @ H.T + R  # S = H P H' + R
        K = self.P @ H.T @ np.linalg.inv(S)  # K = P H' S^-1
        self.x = self.x + K @ y  # x = x + K y
        I_KH = np.eye(4) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ R @ K.T  # P = (I-KH) P (I-KH)' + K R K' (Joseph form)


def rts_smooth(
    xs: NDArray[np.float64], Ps: NDArray[np.float64], Fs: NDArray[np.float64], Qs: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Rauch-Tung-Striebel smoother over filtered states.

    Args:
        xs, Ps: filtered states (n, 4) and covariances (n, 4, 4).
        Fs, Qs: ``Fs[k], Qs[k]`` took state ``k - 1`` to ``k`` (``Fs[0]`` is unused).

    Returns:
        Smoothed states and covariances.
    """
    xs_s, Ps_s = xs.copy(), Ps.copy()
    for k in range(xs.shape[0] - 2, -1, -1):
        F, Q = Fs[k + 1], Qs[k + 1]
        x_pred = F @ xs[k]  # x- = F x
        P_pred = F @ Ps[k] @ F.T + Q  # P- = F P F' + Q
        C = Ps[k] @ F.T @ np.linalg.inv(P_pred)  # C = P F' (P-)^-1
        xs_s[k] = xs[k] + C @ (xs_s[k + 1] - x_pred)  # xs = x + C (xs+ - x-)
        Ps_s[k] = Ps[k] + C @ (Ps_s[k + 1] - P_pred) @ C.T  # Ps = P + C (Ps+ - P-) C'
    return xs_s, Ps_s


def kalman_track(
    t_ns: NDArray[np.int64],
    xy: NDArray[np.float64],
    output_t_ns: NDArray[np.int64] | None = None,
    *,
    position_sigma_m: float = 0.15,
    accel_sigma_m_s2: float = 1.0,
    initial_speed_sigma_m_s: float = 1.0,
    rts: bool = False,
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Filters positions with the constant-velocity model, reporting at measurement and extra times.

    Args:
        t_ns: measurement times (increasing), shape (n,).
        xy: measured positions, shape (n, 2).
        output_t_ns: extra times to report (predictions between measurements).
        position_sigma_m, accel_sigma_m_s2, initial_speed_sigma_m_s: see
            :class:`ConstantVelocityKalman`.
        rts: smooth the filtered states backwards.

    Returns:
        ``(t_ns, xy, cov)``: report times (sorted union), positions (k, 2), position
        covariances (k, 2, 2). Times before the first measurement get the initial state.
    """
    extra = np.asarray(output_t_ns if output_t_ns is not None else [], dtype=np.int64)
    times = np.union1d(np.asarray(t_ns, dtype=np.int64), extra)
    measured = {int(t): z for t, z in zip(np.asarray(t_ns, dtype=np.int64), np.asarray(xy, dtype=float))}
    kf = ConstantVelocityKalman(position_sigma_m, accel_sigma_m_s2, initial_speed_sigma_m_s)
    first = int(np.searchsorted(times, int(np.min(t_ns))))
    n = times.size
    xs, Ps = np.zeros((n, 4)), np.zeros((n, 4, 4))
    Fs, Qs = np.tile(np.eye(4), (n, 1, 1)), np.zeros((n, 4, 4))
    kf.initialize(measured[int(times[first])])
    xs[first], Ps[first] = kf.x, kf.P
    for k in range(first + 1, n):
        Fs[k], Qs[k] = kf.predict((times[k] - times[k - 1]) * 1e-9)
        z = measured.get(int(times[k]))
        if z is not None:
            kf.update(z)
        xs[k], Ps[k] = kf.x, kf.P
    if rts:
        xs[first:], Ps[first:] = rts_smooth(xs[first:], Ps[first:], Fs[first:], Qs[first:])
    xs[:first], Ps[:first] = xs[first], Ps[first]
    return times, xs[:, :2], Ps[:, :2, :2]
