"""A trajectory that stops at every corner of a path: each straight segment flown rest to rest
with the degree-7 smooth step ``sigma(s) = 35 s^4 - 84 s^5 + 70 s^6 - 20 s^7`` (zero velocity,
acceleration and jerk at both ends), so the trajectory never leaves the polyline.

The fallback of the planning server when the minimum-snap trajectory (:mod:`trajectory_qp`)
cannot be kept in free space near tight corners: slower, but as collision-free as the path
itself. Same :class:`~companion.planning.trajectory_qp.Trajectory` representation (degree-7
polynomials in normalised time). Segment durations meet the speed and acceleration limits:
``T = max(sigma'_max L / v_max, sqrt(sigma''_max L / a_max))`` with ``sigma'_max = 35/16`` and
``sigma''_max = 84 sqrt(5) / 25`` (at ``s = 1/2 -+ sqrt(5)/10``).
"""

from __future__ import annotations

import math

import numpy as np

from companion.planning.trajectory_qp import Trajectory, TrajectoryConfig

SIGMA = np.array([0.0, 0.0, 0.0, 0.0, 35.0, -84.0, 70.0, -20.0])  # coefficients of s^0..s^7
SIGMA_D1_MAX = 35.0 / 16.0
SIGMA_D2_MAX = 84.0 * math.sqrt(5.0) / 25.0


def stop_and_go_trajectory(path: np.ndarray, cfg: TrajectoryConfig | None = None) -> Trajectory:
    """Rest-to-rest along each segment of ``path`` (K, 3); zero-length segments are dropped."""
    cfg = cfg or TrajectoryConfig()
    p = np.asarray(path, float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
        raise ValueError("stop_and_go_trajectory: path must be (K >= 2, 3)")
    keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9])
    p = p[keep]
    if len(p) < 2:
        p = np.vstack([p, p])
    d = np.diff(p, axis=0)  # (m, 3)
    L = np.linalg.norm(d, axis=1)
    T = np.maximum(SIGMA_D1_MAX * L / cfg.max_speed_m_s, np.sqrt(SIGMA_D2_MAX * L / cfg.max_accel_m_s2))
    T = np.maximum(T, 1e-3)
    coeffs = d[:, :, None] * SIGMA[None, None, :]
    coeffs[:, :, 0] = p[:-1]
    return Trajectory(coeffs, T)
