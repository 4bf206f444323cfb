"""Altitude Kalman filter with floor tracking (paper Sect. III-B).

State ``x = [z_m, vz_m_s, b_m_s2]``: the vehicle's height up from the world origin (the
take-off floor), its vertical velocity (up) and a vertical accelerometer bias. Prediction uses
the IMU's vertical acceleration in the level frame (``a_up``, gravity removed) at IMU rate:

    z' = z + vz dt + (a_up - b) dt^2 / 2,   vz' = vz + (a_up - b) dt,   b' = b + w_b.

Measurements, per laser scan:

- the down-mirror beams give heights ``h_i`` above the surface under the vehicle (already
  projected to the vertical with roll and pitch). With the surface elevation ``e_s`` (tracked
  below) each says ``z = e_s + h_i``; the update uses their mean with a variance taken from their
  spread (plus the range noise). When the spread is high (an uneven floor, a step, a slab edge
  under the fan) the update is *deferred*: skipped until the beams agree again, and the filter
  coasts on the IMU;
- the up-mirror beams to the ceiling, ``z = e_c - u_i``, as a backup when the floor is not seen;
- the barometer for short gaps: ``z = baro - offset``, the offset learnt while the laser is
  fused (from the first fan on: before it the height is unknown). After ``max_baro_gap_s`` on the
  barometer alone :attr:`AltitudeKF.lower_setpoint` turns on, telling the caller to lower the
  altitude setpoint (the paper's safe behaviour; the companion does it with DO_REPOSITION,
  ``companion/altitude_guard.py``); it turns off with the next laser altitude.

Surface tracking: an innovation that is large but *consistent* over ``surface_confirm_scans``
scans, with a tight fan, while the IMU says the height is continuous, is the surface changing
under the vehicle, not the vehicle moving: ``e_s`` jumps to ``z - h``, or to a known floor's
elevation when it lies within ``floor_snap_m`` of one (leaving a table or a step, the height the
filter drifted while it coasted must not become a permanent offset). A surface that has been
stable for ``floor_confirm_s`` and lies a storey (``min_storey_m``) or more from every known
floor is a *new floor*: a stable floor transition. The floor index is then where the height
lies among the known floor elevations (with hysteresis), so passing over a stairwell hole does
not change the floor, and climbing one storey changes it exactly once.

Storey ceilings: climbing a stairwell shaft, the down beams keep seeing the floor below through
the hole, so the floor above is only *seen* once the vehicle leaves the shaft over its slab. The
ceiling tells earlier: the lowest ceiling confirmed (stable for ``ceiling_confirm_s``) while
flying over the top known floor's own surface is that storey's ceiling, the underside of the
slab above. A vehicle more than ``floor_hysteresis_m`` above it has left the storey: a new floor
is created there at once, its elevation *provisional* (the ceiling's) until its surface is seen
under the vehicle, which then fixes it (no second event). A take-off inside the shaft, or a
building without ceilings, falls back on the surface rule above.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from floorhop.config import Section, param


class AltitudeConfig(Section):
    accel_noise_m_s2: float = param(0.35, "vertical acceleration noise (IMU, attitude error, vibration)", "m/s^2", ge=1e-4)
    bias_walk_m_s3: float = param(0.01, "accelerometer bias random walk", "m/s^3/sqrt(Hz)", ge=0.0)
    range_sigma_m: float = param(0.015, "mirror-beam range noise", "m", ge=1e-4)
    max_spread_m: float = param(0.04, "fan spread (std of the beam heights) above which the update is deferred", "m", ge=0.001)
    min_beams: int = param(4, "valid beams needed in a fan", "", ge=1)
    gate_m: float = param(0.12, "innovation beyond this (and 4 sigma) is a surface change candidate, not a measurement", "m", ge=0.01)
    surface_confirm_scans: int = param(4, "consistent scans that confirm a surface change", "", ge=1)
    surface_consistency_m: float = param(0.05, "candidate surface elevations must agree within this", "m", ge=0.001)
    floor_confirm_s: float = param(1.0, "a new surface must be stable this long to be a floor", "s", ge=0.0)
    min_storey_m: float = param(2.2, "a surface at least this far from every known floor is a new floor", "m", ge=0.5)
    floor_hysteresis_m: float = param(0.3, "height margin around a floor elevation before the floor index changes", "m", ge=0.0)
    baro_sigma_m: float = param(0.3, "barometer height noise", "m", ge=0.01)
    baro_offset_tau_s: float = param(20.0, "time constant of the barometer offset learnt while the laser is fused", "s", ge=0.1)
    max_baro_gap_s: float = param(2.0, "after this long on the barometer alone, ask for a lower setpoint", "s", ge=0.0)
    floor_snap_m: float = param(0.08, "a changed surface this close to a known floor is that floor (its elevation, so the height drift while coasting over a step or table is not kept)", "m", ge=0.0)
    storey_from_ceiling: bool = param(True, "rising above the top floor's confirmed ceiling enters a new storey (see the module docstring)")
    ceiling_confirm_s: float = param(0.5, "a ceiling seen over a floor's surface must be stable this long to be the storey's ceiling", "s", ge=0.0)


@dataclass
class FloorEvent:
    t_s: float
    floor_index: int
    floor_elevation_m: float
    new_floor: bool


@dataclass
class AltitudeState:
    t_s: float
    z_m: float
    vz_m_s: float
    z_sigma_m: float
    surface_elevation_m: float
    floor_index: int
    floor_elevation_m: float
    source: str  # "down", "up", "baro", "imu"


class AltitudeKF:
    """Step object; see the module docstring. Heights in metres up from the take-off floor."""

    def __init__(self, cfg: AltitudeConfig | None = None, z0_m: float = 0.0, t0_s: float = 0.0):
        self.cfg = cfg or AltitudeConfig()
        self.x = np.array([z0_m, 0.0, 0.0])
        self.P = np.diag([0.05**2, 0.05**2, 0.2**2])
        self.t_s = t0_s
        self.surface_m = 0.0
        self.ceiling_m: float | None = None
        self.floors = [0.0]  # known floor elevations, ascending
        self.provisional: set[int] = set()  # indices of floors whose elevation is still the ceiling's
        self.storey_ceilings: dict[int, float] = {}  # floor index -> confirmed ceiling elevation above it
        self._ceiling_candidate: tuple[float, float] | None = None  # (elevation, since t_s)
        self.floor_index = 0
        self.source = "imu"
        self.events: list[FloorEvent] = []
        self.deferred = 0
        self._candidates: list[float] = []
        self._surface_since_s = t0_s
        self._surface_is_floor = True
        self._baro_offset: float | None = None
        self._last_laser_s = t0_s
        self._initialised = False

    # --- prediction -------------------------------------------------------------------------
    def predict(self, t_s: float, a_up_m_s2: float) -> None:
        dt = t_s - self.t_s
        if dt <= 0:
            return
        self.t_s = t_s
        a = a_up_m_s2 - self.x[2]
        z, vz, b = self.x
        self.x = np.array([z + vz * dt + 0.5 * a * dt * dt, vz + a * dt, b])
        F = np.array([[1, dt, -0.5 * dt * dt], [0, 1, -dt], [0, 0, 1]])
        qa = self.cfg.accel_noise_m_s2 ** 2
        G = np.array([0.5 * dt * dt, dt, 0.0])
        Q = qa * np.outer(G, G) / max(dt, 1e-4) * dt  # white acceleration noise over dt
        Q[2, 2] += self.cfg.bias_walk_m_s3 ** 2 * dt
        self.P = F @ self.P @ F.T + Q

    # --- measurements -----------------------------------------------------------------------
    def _update(self, z_meas: float, var: float) -> None:
        H = np.array([1.0, 0.0, 0.0])
        S = self.P[0, 0] + var
        K = self.P[:, 0] / S
        self.x = self.x + K * (z_meas - self.x[0])
        self.P = self.P - np.outer(K, H @ self.P)
        self.P = 0.5 * (self.P + self.P.T)

    def update_laser(self, t_s: float, down_heights_m: np.ndarray, up_heights_m: np.ndarray | None = None) -> str:
        """Fuse one scan's mirror beams (vertical distances, m; NaN/inf = invalid). Returns what
        was done: ``down``, ``deferred``, ``surface_candidate``, ``surface_change``, ``up``, ``none``."""
        cfg = self.cfg
        d = np.asarray(down_heights_m, float)
        d = d[np.isfinite(d)]
        result = "none"
        if len(d) >= cfg.min_beams:
            h = float(np.median(d))
            spread = float(np.std(d))
            if spread > cfg.max_spread_m:
                self.deferred += 1
                result = "deferred"
            else:
                var = cfg.range_sigma_m ** 2 / len(d) + spread ** 2
                if not self._initialised:  # the first good fan sets the height on the take-off floor
                    self.x[0] = self.surface_m + h
                    self._initialised = True
                nu = self.surface_m + h - self.x[0]
                gate = max(cfg.gate_m, 4.0 * np.sqrt(self.P[0, 0] + var))
                if abs(nu) <= gate:
                    self._candidates.clear()
                    self._update(self.surface_m + h, var)
                    self._laser_fused(t_s, "down")
                    result = "down"
                else:
                    result = self._surface_candidate(t_s, self.x[0] - h)
        if result in ("none", "deferred", "surface_candidate") and up_heights_m is not None:
            if self._update_up(t_s, np.asarray(up_heights_m, float)):
                result = "up" if result == "none" else result
        if result == "down":
            self._track_ceiling(t_s, np.asarray(up_heights_m, float) if up_heights_m is not None else None)
        self._update_floor(t_s)
        return result

    def _surface_candidate(self, t_s: float, e_new: float) -> str:
        cfg = self.cfg
        self._candidates.append(e_new)
        c = np.array(self._candidates[-cfg.surface_confirm_scans:])
        if len(c) >= cfg.surface_confirm_scans and np.ptp(c) <= 2 * cfg.surface_consistency_m:
            self.surface_m = float(np.mean(c))
            self._candidates.clear()
            self._surface_since_s = t_s
            near = int(np.argmin([abs(self.surface_m - f) for f in self.floors]))
            d = abs(self.surface_m - self.floors[near])
            self._surface_is_floor = d < 0.5 * cfg.min_storey_m
            if self._surface_is_floor and near in self.provisional:  # a storey entered from below: its floor seen
                self.provisional.discard(near)
                self.floors[near] = self.surface_m
            elif d <= cfg.floor_snap_m:  # back over a known floor: its elevation, not the coasting's drift
                self.surface_m = self.floors[near]
            return "surface_change"
        return "surface_candidate"

    def _update_up(self, t_s: float, u: np.ndarray) -> bool:
        u = u[np.isfinite(u)]
        if self.ceiling_m is None or len(u) < self.cfg.min_beams or np.std(u) > self.cfg.max_spread_m:
            return False
        z_meas = self.ceiling_m - float(np.median(u))
        var = self.cfg.range_sigma_m ** 2 / len(u) + float(np.var(u)) + 0.02 ** 2
        if abs(z_meas - self.x[0]) > max(self.cfg.gate_m, 4 * np.sqrt(self.P[0, 0] + var)):
            return False
        self._update(z_meas, var)
        self._laser_fused(t_s, "up")
        return True

    def _track_ceiling(self, t_s: float, u: np.ndarray | None) -> None:
        if u is None:
            return
        u = u[np.isfinite(u)]
        if len(u) >= self.cfg.min_beams and np.std(u) <= self.cfg.max_spread_m:
            self.ceiling_m = self.x[0] + float(np.median(u))
            self._storey_ceiling(t_s, self.ceiling_m)
        else:
            self._ceiling_candidate = None

    def _storey_ceiling(self, t_s: float, c: float) -> None:
        """Confirm the ceiling above the current floor while over that floor's own surface."""
        cfg = self.cfg
        k = self.floor_index
        over_floor = (self._surface_is_floor and k not in self.provisional
                      and abs(self.surface_m - self.floors[k]) <= cfg.surface_consistency_m)
        cand = self._ceiling_candidate
        if not over_floor or cand is None or abs(c - cand[0]) > cfg.surface_consistency_m:
            self._ceiling_candidate = (c, t_s) if over_floor else None
            return
        if t_s - cand[1] >= cfg.ceiling_confirm_s:
            self.storey_ceilings[k] = min(self.storey_ceilings.get(k, np.inf), cand[0])

    def _laser_fused(self, t_s: float, source: str) -> None:
        self.source = source
        self._last_laser_s = t_s

    def update_baro(self, t_s: float, baro_height_m: float) -> None:
        """Barometric height (m up, any datum). Learns its offset while the laser is fused; fuses it
        only when the laser has been silent for longer than a scan or two."""
        if not np.isfinite(baro_height_m) or not self._initialised:
            return  # before the first fan the height is unknown: an offset learnt now would be off by it
        gap = t_s - self._last_laser_s
        off = baro_height_m - self.x[0]
        if self._baro_offset is None:
            self._baro_offset = off
        if gap < 0.1:
            a = min(1.0, 0.02 / self.cfg.baro_offset_tau_s * 5)
            self._baro_offset += a * (off - self._baro_offset)
            return
        self._update(baro_height_m - self._baro_offset, self.cfg.baro_sigma_m ** 2)
        self.source = "baro"

    # --- floors -----------------------------------------------------------------------------
    def _update_floor(self, t_s: float) -> None:
        cfg = self.cfg
        if not self._surface_is_floor and t_s - self._surface_since_s >= cfg.floor_confirm_s:
            if min(abs(self.surface_m - f) for f in self.floors) >= cfg.min_storey_m:
                self.floors.append(self.surface_m)
                self.floors.sort()
                self._surface_is_floor = True
                self._set_floor(t_s, self.floors.index(self.surface_m), new=True)
                return
            self._surface_is_floor = True  # a step or a table: a surface, not a floor
        z = self.x[0]
        k = self.floor_index
        top = len(self.floors) - 1
        ceiling = self.storey_ceilings.get(top)
        if (cfg.storey_from_ceiling and k == top and ceiling is not None
                and z > ceiling + cfg.floor_hysteresis_m and ceiling - self.floors[top] >= cfg.min_storey_m * 0.5):
            self.floors.append(ceiling)  # provisional: the slab's underside, until its surface is seen
            self.provisional.add(top + 1)
            self._set_floor(t_s, top + 1, new=True)
            return
        if k + 1 < len(self.floors) and z > self.floors[k + 1] + cfg.floor_hysteresis_m:
            self._set_floor(t_s, k + 1, new=False)
        elif k > 0 and z < self.floors[k] - cfg.floor_hysteresis_m:
            self._set_floor(t_s, k - 1, new=False)

    def _set_floor(self, t_s: float, k: int, new: bool) -> None:
        if k == self.floor_index and not new:
            return
        self.floor_index = k
        self.events.append(FloorEvent(t_s, k, self.floors[k], new))

    # --- output -----------------------------------------------------------------------------
    @property
    def initialised(self) -> bool:
        """A down fan has set the height on the take-off floor (before that nothing is known)."""
        return self._initialised

    @property
    def lower_setpoint(self) -> bool:
        """True after ``max_baro_gap_s`` without a laser altitude (the caller lowers its setpoint)."""
        return self.t_s - self._last_laser_s > self.cfg.max_baro_gap_s

    def state(self) -> AltitudeState:
        return AltitudeState(self.t_s, float(self.x[0]), float(self.x[1]), float(np.sqrt(self.P[0, 0])),
                             self.surface_m, self.floor_index, self.floors[self.floor_index], self.source)
