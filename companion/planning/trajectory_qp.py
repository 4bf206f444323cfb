"""A smooth, dynamically feasible trajectory through a planned path: minimum-snap polynomials
with corridor constraints, solved with OSQP (paper Sect. II-E: the trajectory the vehicle's
position controller follows).

Per axis and per segment ``i`` (waypoints ``P_i -> P_{i+1}``, duration ``T_i``) a degree-7
polynomial in the *normalised* time ``s = t / T_i`` in [0, 1] (so the basis is well conditioned
whatever the durations; STACK_NOTES: raw time powers took OSQP 12-19k iterations):

    p_i(s) = sum_k c_ik s^k,   d^n p / dt^n = T_i^-n d^n p / ds^n.

Cost: ``sum_i T_i^-7 int_0^1 (d^4 p_i / ds^4)^2 ds`` (snap), a quadratic form in the c_ik.
Equalities: waypoints at both ends of each segment; velocity, acceleration and jerk continuous
at interior waypoints; rest (zero velocity and acceleration) at start and end. Inequalities: at
``samples`` points inside each segment the trajectory stays inside the segment's bounding box
grown by ``corridor_m`` (per segment if given: the room the free space leaves beside it, so a
1 m door's segment gets a few centimetres; a box corridor, so the three axes are independent
QPs; a caller with a configuration space checks the result and subdivides a segment that leaves
free space, see :func:`safe_trajectory`). Segment
durations come from a trapezoidal speed profile (``allocation``: one profile along the whole path
that cruises between the rests and slows at turns, :func:`profile_durations`, falling back to
rest-to-rest segments when that pace has no solution; or each segment rest-to-rest); if the result
exceeds the speed or acceleration limit the durations are stretched and the QP solved again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from floorhop.config import Section, param

DEG = 7
NC = DEG + 1


class TrajectoryConfig(Section):
    max_speed_m_s: float = param(1.0, "speed limit", "m/s", ge=0.05, le=20.0)
    max_accel_m_s2: float = param(1.0, "acceleration limit", "m/s^2", ge=0.05, le=20.0)
    corridor_m: float = param(0.2, "largest deviation from the straight path segments (per axis)", "m", ge=0.01, le=5.0)
    samples: int = param(8, "corridor checks per segment", "", ge=1, le=100)
    max_rescale: int = param(6, "times the durations may be stretched to meet the limits", "", ge=0, le=50)
    allocation: str = param("profile", "segment durations: 'segment' each a rest-to-rest trapezoid (a lower bound), 'profile' one trapezoidal speed profile along the whole path, slowing at corners (a cruise speed between rests; see profile_durations)", pattern="^(segment|profile)$")


@dataclass
class Trajectory:
    """Piecewise polynomials: ``coeffs`` (segments, 3, 8) in normalised time, ``durations`` (s)."""

    coeffs: np.ndarray
    durations: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(self.durations.sum())

    def sample(self, t_s: np.ndarray | float, derivative: int = 0) -> np.ndarray:
        """Position (or its ``derivative``-th time derivative) at times ``t_s`` -> (N, 3)."""
        t = np.atleast_1d(np.asarray(t_s, float))
        ends = np.cumsum(self.durations)
        i = np.clip(np.searchsorted(ends, t, side="right"), 0, len(self.durations) - 1)
        T = self.durations[i]
        s = np.clip((t - (ends[i] - T)) / T, 0.0, 1.0)
        basis = _basis(s, derivative) / T[:, None] ** derivative  # (N, 8)
        return np.einsum("nk,nak->na", basis, self.coeffs[i])


def _basis(s: np.ndarray, n: int) -> np.ndarray:
    """Row k: d^n/ds^n s^k at each s -> (len(s), 8)."""
    s = np.atleast_1d(s)
    out = np.zeros((len(s), NC))
    for k in range(n, NC):
        out[:, k] = math.perm(k, n) * s ** (k - n)
    return out


def _snap_hessian() -> np.ndarray:
    """int_0^1 (d^4 p/ds^4)^2 ds = c^T Q c."""
    Q = np.zeros((NC, NC))
    for i in range(4, NC):
        for j in range(4, NC):
            Q[i, j] = math.perm(i, 4) * math.perm(j, 4) / (i + j - 7)
    return Q


_Q4 = _snap_hessian()


def segment_durations(path: np.ndarray, v: float, a: float) -> np.ndarray:
    """Trapezoidal-profile time of each segment taken alone (rest to rest), a lower bound."""
    d = np.linalg.norm(np.diff(path, axis=0), axis=1)
    t_acc = v / a
    d_acc = v * t_acc
    return np.where(d >= d_acc, d / v + t_acc, 2.0 * np.sqrt(np.maximum(d, 1e-6) / a))


def profile_durations(path: np.ndarray, v: float, a: float, corridor_m=None) -> np.ndarray:
    """Segment times of one trapezoidal speed profile (cruise ``v`` m/s, ``a`` m/s^2) along the
    whole path, at rest at both ends and capped at each interior waypoint by its turn
    (``v (1 + cos turn) / 2``: straight on full speed, a right angle half, a reversal a stop) and,
    at a turn, by the narrower corridor beside it (``sqrt(2 a corridor)``: the turn's radius)."""
    path = np.asarray(path, float)
    dv = np.diff(path, axis=0)
    d = np.linalg.norm(dv, axis=1)
    u = dv / np.maximum(d, 1e-9)[:, None]
    cos_turn = np.sum(u[:-1] * u[1:], axis=1)
    cap = np.zeros(len(path))
    cap[1:-1] = v * np.clip(0.5 * (1.0 + cos_turn), 0.0, 1.0)
    if corridor_m is not None and len(path) > 2:
        c = np.broadcast_to(np.asarray(corridor_m, float), (len(d),))
        turn = cos_turn < 0.985  # more than 10 degrees
        cap[1:-1] = np.where(turn, np.minimum(cap[1:-1], np.sqrt(2.0 * a * np.minimum(c[:-1], c[1:]))), cap[1:-1])
    w = cap.copy()
    for i in range(len(d)):  # reachable accelerating forwards, then braking backwards
        w[i + 1] = min(w[i + 1], math.sqrt(w[i] ** 2 + 2.0 * a * d[i])) if i + 1 < len(d) else 0.0
    for i in range(len(d) - 1, -1, -1):
        w[i] = min(w[i], math.sqrt(w[i + 1] ** 2 + 2.0 * a * d[i]))
    v0, v1 = w[:-1], w[1:]
    vp = np.minimum(v, np.sqrt(np.maximum(a * d + 0.5 * (v0 ** 2 + v1 ** 2), 1e-12)))
    cruise = np.maximum(d - (2.0 * vp ** 2 - v0 ** 2 - v1 ** 2) / (2.0 * a), 0.0)
    return np.maximum((2.0 * vp - v0 - v1) / a + cruise / vp, 1e-3)


def _solve_axis(x: np.ndarray, T: np.ndarray, corridor, samples: int) -> np.ndarray:
    m = len(T)
    corridor = np.broadcast_to(np.asarray(corridor, float), (m,))
    nvar = m * NC
    T_ref = float(np.mean(T))  # scale the cost to order one: OSQP converges badly on 1e-5-sized Hessians
    P = sp.block_diag([_Q4 * (T_ref / Ti) ** 7 for Ti in T], format="csc")
    rows, lo, hi = [], [], []

    def row(entries: dict[int, np.ndarray], value_lo: float, value_hi: float) -> None:
        r = np.zeros(nvar)
        for seg, vec in entries.items():
            r[seg * NC:(seg + 1) * NC] += vec
        norm = np.linalg.norm(r)  # unit rows: derivative rows scaled by T^-n would be tiny otherwise
        rows.append(r / norm)
        lo.append(value_lo / norm)
        hi.append(value_hi / norm)

    b0, b1 = {n: _basis(np.array([0.0]), n)[0] for n in range(4)}, {n: _basis(np.array([1.0]), n)[0] for n in range(4)}
    for i in range(m):
        row({i: b0[0]}, x[i], x[i])
        row({i: b1[0]}, x[i + 1], x[i + 1])
    for n in (1, 2):  # rest at both ends
        row({0: b0[n] / T[0] ** n}, 0.0, 0.0)
        row({m - 1: b1[n] / T[-1] ** n}, 0.0, 0.0)
    for i in range(m - 1):  # continuity of velocity, acceleration, jerk
        for n in (1, 2, 3):
            row({i: b1[n] / T[i] ** n, i + 1: -b0[n] / T[i + 1] ** n}, 0.0, 0.0)
    s = (np.arange(samples) + 1) / (samples + 1)
    bs = _basis(s, 0)
    for i in range(m):
        a, b = min(x[i], x[i + 1]) - corridor[i], max(x[i], x[i + 1]) + corridor[i]
        for j in range(samples):
            row({i: bs[j]}, a, b)
    A = sp.csc_matrix(np.array(rows))
    solver = osqp.OSQP()
    solver.setup(P, np.zeros(nvar), A, np.array(lo), np.array(hi), verbose=False, polishing=True,
                 eps_abs=1e-6, eps_rel=1e-6, max_iter=40000)
    res = solver.solve(raise_error=False)
    if res.info.status not in ("solved", "solved inaccurate") or res.x is None or not np.all(np.isfinite(res.x)):
        raise RuntimeError(f"trajectory QP failed: {res.info.status}")
    return res.x.reshape(m, NC)


def min_snap_trajectory(path: np.ndarray, cfg: TrajectoryConfig | None = None,
                        corridor_m: np.ndarray | None = None) -> Trajectory:
    """Minimum-snap trajectory through ``path`` (K, 3) within the corridor and the limits.
    ``corridor_m`` (K-1,) m: a corridor per segment (e.g. the room a configuration space leaves
    beside it: narrow in a door), never wider than ``cfg.corridor_m``; default that everywhere."""
    cfg = cfg or TrajectoryConfig()
    path = np.asarray(path, float)
    if len(path) < 2:
        raise ValueError("a trajectory needs at least two waypoints")
    corridor = np.full(len(path) - 1, cfg.corridor_m)
    if corridor_m is not None:
        c = np.asarray(corridor_m, float).reshape(-1)
        if c.shape != corridor.shape or not np.all(np.isfinite(c)) or np.any(c < 0):
            raise ValueError(f"corridor_m must be {len(corridor)} finite widths >= 0, got {c}")
        corridor = np.minimum(corridor, c)
    T = segment_durations(path, cfg.max_speed_m_s, cfg.max_accel_m_s2)
    if cfg.allocation == "profile":  # the smooth trajectory through a trapezoid's times needs ~1.6x its acceleration
        try:
            return _fit(path, profile_durations(path, cfg.max_speed_m_s, 0.6 * cfg.max_accel_m_s2, corridor), corridor, cfg)
        except RuntimeError:  # no solution at that pace (tight corridors at corners): rest-to-rest segment times
            pass
    return _fit(path, T, corridor, cfg)


def _fit(path: np.ndarray, T: np.ndarray, corridor: np.ndarray, cfg: TrajectoryConfig) -> Trajectory:
    """Solve with durations ``T``, stretched until the speed and acceleration limits hold."""
    for _ in range(cfg.max_rescale + 1):
        coeffs = np.stack([_solve_axis(path[:, a], T, corridor, cfg.samples) for a in range(3)], axis=1)
        traj = Trajectory(coeffs, T.copy())
        t = np.linspace(0.0, traj.duration_s, 400)
        v = np.linalg.norm(traj.sample(t, 1), axis=1).max()
        acc = np.linalg.norm(traj.sample(t, 2), axis=1).max()
        scale = max(v / cfg.max_speed_m_s, math.sqrt(acc / cfg.max_accel_m_s2))
        if scale <= 1.02:
            return traj
        T = T * min(scale, 2.0) * 1.02
    return traj


def safe_trajectory(path: np.ndarray, is_free, cfg: TrajectoryConfig | None = None, max_splits: int = 8,
                    check_step_s: float = 0.05, corridor_of=None) -> Trajectory:
    """:func:`min_snap_trajectory`, then sample it every ``check_step_s`` against ``is_free``
    ((N, 3) -> (N,) bool); split each segment that leaves free space at its midpoint (the straight
    path there is free) and solve again (Richter, Bry and Roy's fix). ``corridor_of``: path
    (K, 3) -> per-segment corridor (K-1,) m (see :func:`min_snap_trajectory`), asked again after
    each split."""
    path = np.asarray(path, float)
    for _ in range(max_splits + 1):
        tr = min_snap_trajectory(path, cfg, None if corridor_of is None else corridor_of(path))
        t = np.arange(0.0, tr.duration_s, check_step_s)
        bad = ~is_free(tr.sample(t))
        if not bad.any():
            return tr
        ends = np.cumsum(tr.durations)
        segs = np.unique(np.searchsorted(ends, t[bad], side="right"))
        new = [path[0]]
        for i in range(len(path) - 1):
            if i in segs:
                new.append(0.5 * (path[i] + path[i + 1]))
            new.append(path[i + 1])
        path = np.array(new)
    raise RuntimeError("no collision-free smooth trajectory after subdividing the path")
