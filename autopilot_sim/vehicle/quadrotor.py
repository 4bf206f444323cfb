"""6-DOF rigid-body quadrotor with first-order motors, rotor drag and floor contact (pure step object).

The simulated airframe of the paper's vehicle class (Shen, Michael, Kumar, ICRA 2011, Sect. II:
AscTec Pelican with payload; parameters in ``params.QuadrotorParams``).

Frames and conventions (``floorhop.geometry``): world NED, body FRD, ``q = [w, x, y, z]`` body->world.
Positive yaw (rotation about body +z, which points down) is clockwise seen from above.

Motors, PX4 quad-X order and spin directions (PX4 ``quad_x`` geometry; a rotor spinning
counter-clockwise seen from above pushes the body clockwise, i.e. positive yaw torque):

====  ===========  ==========  ================  ===========================
 i     position     spin        (x, y) in FRD     yaw torque on the body
====  ===========  ==========  ================  ===========================
 1     front-right  CCW         (+a, +a)          +k_m w1^2
 2     rear-left    CCW         (-a, -a)          +k_m w2^2
 3     front-left   CW          (+a, -a)          -k_m w3^2
 4     rear-right   CW          (-a, +a)          -k_m w4^2
====  ===========  ==========  ================  ===========================

with ``a = arm_length / sqrt(2)``. Thrust ``T_i = k_f w_i^2`` acts along body -z; roll torque
``a (-T1 + T2 + T3 - T4)``, pitch torque ``a (T1 - T2 + T3 - T4)``.

Command interface: ``u_i`` in [0, 1] sets the target rotor speed ``w_target = u_i * w_max``; the
rotor follows with a first-order lag (time constant ``motor_tau_s``, discretised exactly). At
steady state ``T_i = k_f (u_i w_max)^2``: thrust is proportional to ``u^2``, so a mixer inverts a
wanted thrust with ``u = sqrt(T / k_f) / w_max`` (:func:`motor_command_for_thrust`). Commands
above 1 are clipped to 1, below 0 to 0, and NaN/inf are treated as 0 (motor off).

Forces (world frame): thrust; rotor drag ``-c_rd * sum(w) * v_xy`` on the body-horizontal
air-relative velocity (rotor-drag models, e.g. Faessler et al., RA-L 2018); quadratic airframe
drag ``-c_q |v| v``; gravity; the caller's external force; floor contact. Torques: rotors,
linear rate damping, gyroscopic ``-omega x J omega``, the caller's external torque.

Integration (semi-implicit, chosen over RK4 for speed at 500 Hz in Python): exact motor lag,
forces at the new rotor speeds, body rates updated first, then the attitude by the exact
exponential map of the new rate (renormalised), velocity, and position by the trapezoid of old
and new velocity (exact for constant acceleration, so free fall gives z = g t^2 / 2).
Everything is scalar float maths: one step costs about 6-10 us (``tools/bench/bench_airframe.py``).

Floor contact: the caller passes ``floor_z_ned_m``, the NED z of the floor surface beneath the
vehicle (from the building: ``p_z + Proximity.floor_below_m``; ``inf`` when there is none). When
the gear (``gear_height_m`` below the centre of mass) reaches the floor while moving down, the
vehicle is held on it with zero vertical velocity; the contact impulse gives Coulomb friction on
horizontal and yaw motion, and while the floor bears weight the gear holds the airframe level.
The contact force is included in :attr:`Quadrotor.specific_force_frd_m_s2` (an accelerometer on
the ground reads ``-g`` along body z; a touchdown shows up as a one-step impulse). That property is
the *mean* specific force over the steps since it was last read (an integrating accelerometer, whose
delta velocity is exact): an IMU sampled at a lower rate than the physics (250 Hz on 500 Hz) then
sees a one-step impulse with its true delta velocity, not twice it or nothing, as a point sample of
the last step would (which made EKF 2 lose the height for ~1 s at every touchdown).

Walls, ceilings and obstacles: :meth:`Quadrotor.apply_contact` projects the body out of a surface
along its normal and removes the velocity into it (restitution and Coulomb friction), as a rigid
body in Gazebo does; ``contact.py`` finds the contacts from the building's proximity and the
simulator applies them after each step (``collisions.CollisionMonitor`` still records each one).

API::

    quad = Quadrotor(params, state=None)            # state default: at rest at the origin, level
    s = quad.step(motor_cmd, dt_s, f_ext_ned_n=None, tau_ext_frd_nm=None, floor_z_ned_m=inf)
    quad.apply_contact(normal_ned, depth_m, restitution=0.0, friction=0.0)   # -> approach speed (m/s)
    quad.specific_force_frd_m_s2; quad.rotor_thrust_n; quad.hover_command(); quad.state
    resting_state(params, north_m, east_m, floor_z_ned_m, yaw_rad=0.0)
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from autopilot_sim.vehicle.params import QuadrotorParams

log = logging.getLogger(__name__)

_SQRT1_2 = math.sqrt(0.5)


def _zeros3() -> np.ndarray:
    return np.zeros(3)


@dataclass
class QuadrotorState:
    """Full airframe state (ground truth). Copies: changing them does not change the vehicle.

    ``position_ned_m`` centre of mass (m, NED); ``velocity_ned_m_s`` (m/s, NED); ``q`` [w, x, y, z]
    body->world; ``omega_frd_rad_s`` body rates (rad/s, FRD); ``rotor_speed_rad_s`` (4,) in PX4
    order; ``on_ground`` true while the floor holds the vehicle.
    """

    position_ned_m: np.ndarray = field(default_factory=_zeros3)
    velocity_ned_m_s: np.ndarray = field(default_factory=_zeros3)
    q: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    omega_frd_rad_s: np.ndarray = field(default_factory=_zeros3)
    rotor_speed_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(4))
    on_ground: bool = False


def resting_state(params: QuadrotorParams, north_m: float, east_m: float, floor_z_ned_m: float,
                  yaw_rad: float = 0.0) -> QuadrotorState:
    """The vehicle standing level on its gear on a floor at NED z ``floor_z_ned_m``, motors stopped."""
    return QuadrotorState(
        position_ned_m=np.array([north_m, east_m, floor_z_ned_m - params.gear_height_m], dtype=float),
        q=np.array([math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad)]),
        on_ground=True,
    )


def motor_command_for_thrust(params: QuadrotorParams, thrust_n):
    """Inverse of the steady-state motor map: the command u in [0, 1] giving rotor thrust ``thrust_n`` (N)."""
    t = np.clip(np.asarray(thrust_n, dtype=float), 0.0, None)
    return np.clip(np.sqrt(t / params.k_f_n_s2_rad2) / params.w_max_rad_s, 0.0, 1.0)


def _vec(v, n: int, name: str) -> list[float]:
    """A length-n list of floats from an array-like, or ValueError naming the argument."""
    out = v.tolist() if isinstance(v, np.ndarray) else list(v)
    if len(out) != n:
        raise ValueError(f"{name}: expected {n} values, got {len(out)}")
    return [float(x) for x in out]


class Quadrotor:
    """The airframe as a step object; see the module docstring for conventions and the model."""

    def __init__(self, params: QuadrotorParams | None = None, state: QuadrotorState | None = None):
        self.params = p = params if params is not None else QuadrotorParams()
        self._m = p.mass_kg
        self._ixx, self._iyy, self._izz = p.inertia_xx_kg_m2, p.inertia_yy_kg_m2, p.inertia_zz_kg_m2
        self._a = p.arm_length_m * _SQRT1_2
        self._kf, self._km, self._wmax = p.k_f_n_s2_rad2, p.k_m_nm_s2_rad2, p.w_max_rad_s
        self._tau = p.motor_tau_s
        self._crd, self._cq, self._cw = p.rotor_drag_n_s_m_rad, p.airframe_drag_n_s2_m2, p.angular_drag_nm_s_rad
        self._g, self._h, self._mu, self._rg = p.gravity_m_s2, p.gear_height_m, p.ground_friction, p.gear_radius_m
        self._alpha_dt = -1.0
        self._alpha = 0.0
        self._sf = [0.0, 0.0, -self._g]
        self._sf_sum, self._sf_dt = [0.0, 0.0, 0.0], 0.0  # dt-weighted sum since the last read
        self.reset(state if state is not None else QuadrotorState())

    # --- state ---------------------------------------------------------------------------------
    def reset(self, state: QuadrotorState) -> None:
        """Replace the state (validated: finite, right sizes; q is renormalised)."""
        p = _vec(state.position_ned_m, 3, "position_ned_m")
        v = _vec(state.velocity_ned_m_s, 3, "velocity_ned_m_s")
        q = _vec(state.q, 4, "q")
        w = _vec(state.omega_frd_rad_s, 3, "omega_frd_rad_s")
        r = _vec(state.rotor_speed_rad_s, 4, "rotor_speed_rad_s")
        allv = p + v + q + w + r
        if not all(math.isfinite(x) for x in allv):
            raise ValueError("QuadrotorState has non-finite values")
        nq = math.sqrt(sum(x * x for x in q))
        if nq < 1e-9:
            raise ValueError("QuadrotorState.q has zero norm")
        if any(x < 0 for x in r):
            raise ValueError("rotor speeds must be >= 0")
        self._p, self._v, self._w, self._r = p, v, w, r
        self._q = [x / nq for x in q]
        self._on_ground = bool(state.on_ground)
        self._sf = self._gravity_reaction() if self._on_ground else [0.0, 0.0, 0.0]
        self._sf_sum, self._sf_dt = [0.0, 0.0, 0.0], 0.0

    @property
    def state(self) -> QuadrotorState:
        """A copy of the current state."""
        return QuadrotorState(np.array(self._p), np.array(self._v), np.array(self._q), np.array(self._w),
                              np.array(self._r), self._on_ground)

    @property
    def specific_force_frd_m_s2(self) -> np.ndarray:
        """What an ideal integrating accelerometer measured since this was last read: the time mean of
        (total non-gravitational force)/m in body FRD over the steps since then, contact forces
        included (m/s^2). Read after every step it is that step's value; with no step since the last
        read it repeats that read. Resting level on a floor: ``[0, 0, -g]``."""
        if self._sf_dt > 0.0:
            k = 1.0 / self._sf_dt
            a = self._sf_sum
            self._sf = [a[0] * k, a[1] * k, a[2] * k]
            self._sf_sum, self._sf_dt = [0.0, 0.0, 0.0], 0.0
        return np.array(self._sf)

    @property
    def rotor_thrust_n(self) -> np.ndarray:
        """Thrust of each rotor now, ``k_f w_i^2`` (N), PX4 order."""
        kf = self._kf
        return np.array([kf * w * w for w in self._r])

    def hover_command(self) -> float:
        """The command u (all four motors) whose steady thrust equals the weight: sqrt(m g / 4 k_f) / w_max."""
        return self.params.hover_command()

    # --- dynamics ------------------------------------------------------------------------------
    def step(self, motor_cmd, dt_s: float, f_ext_ned_n=None, tau_ext_frd_nm=None,
             floor_z_ned_m: float = math.inf) -> QuadrotorState:
        """Advance by ``dt_s`` (s, > 0) with motor commands ``motor_cmd`` (4,), PX4 order, in [0, 1].

        ``f_ext_ned_n`` external force (N, world NED, e.g. from ``AeroEffects``), ``tau_ext_frd_nm``
        external torque (N m, body FRD), ``floor_z_ned_m`` NED z of the floor surface beneath (``inf``:
        none). Returns the new state (a copy).
        """
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be positive and finite, got {dt_s!r}")
        u = motor_cmd.tolist() if isinstance(motor_cmd, np.ndarray) else list(motor_cmd)
        if len(u) != 4:
            raise ValueError(f"motor_cmd: expected 4 values, got {len(u)}")
        fx = fy = fz = 0.0
        if f_ext_ned_n is not None:
            fx, fy, fz = _vec(f_ext_ned_n, 3, "f_ext_ned_n")
        tx = ty = tz = 0.0
        if tau_ext_frd_nm is not None:
            tx, ty, tz = _vec(tau_ext_frd_nm, 3, "tau_ext_frd_nm")
        if not math.isfinite(fx + fy + fz + tx + ty + tz):
            raise ValueError("external force/torque must be finite")
        if floor_z_ned_m != floor_z_ned_m:
            raise ValueError("floor_z_ned_m is NaN (pass inf when there is no floor)")

        # 1. motors: exact first-order lag towards u * w_max
        if dt_s != self._alpha_dt:
            self._alpha = -math.expm1(-dt_s / self._tau)
            self._alpha_dt = dt_s
        al, wmax, r = self._alpha, self._wmax, self._r
        for i in range(4):
            ui = u[i]
            ui = 0.0 if not (ui > 0.0) or ui == math.inf else (1.0 if ui > 1.0 else float(ui))
            r[i] += (ui * wmax - r[i]) * al
        w1, w2, w3, w4 = r
        kf = self._kf
        s1, s2, s3, s4 = w1 * w1, w2 * w2, w3 * w3, w4 * w4
        t1, t2, t3, t4 = kf * s1, kf * s2, kf * s3, kf * s4
        thrust = t1 + t2 + t3 + t4
        a = self._a
        cw = self._cw
        ox, oy, oz = self._w
        mx = a * (-t1 + t2 + t3 - t4) - cw * ox + tx
        my = a * (t1 - t2 + t3 - t4) - cw * oy + ty
        mz = self._km * (s1 + s2 - s3 - s4) - cw * oz + tz

        # 2. forces in the world frame (rotation from the current attitude)
        qw, qx, qy, qz = self._q
        r00 = 1.0 - 2.0 * (qy * qy + qz * qz); r01 = 2.0 * (qx * qy - qw * qz); r02 = 2.0 * (qx * qz + qw * qy)
        r10 = 2.0 * (qx * qy + qw * qz); r11 = 1.0 - 2.0 * (qx * qx + qz * qz); r12 = 2.0 * (qy * qz - qw * qx)
        r20 = 2.0 * (qx * qz - qw * qy); r21 = 2.0 * (qy * qz + qw * qx); r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        vx, vy, vz = self._v
        m = self._m
        # body-frame air velocity (still air; wind enters as an external force from AeroEffects)
        bx = r00 * vx + r10 * vy + r20 * vz
        by = r01 * vx + r11 * vy + r21 * vz
        kd = self._crd * (w1 + w2 + w3 + w4)
        fbx, fby, fbz = -kd * bx, -kd * by, -thrust
        sp = math.sqrt(vx * vx + vy * vy + vz * vz) * self._cq
        ax = (r00 * fbx + r01 * fby + r02 * fbz - sp * vx + fx) / m
        ay = (r10 * fbx + r11 * fby + r12 * fbz - sp * vy + fy) / m
        az = (r20 * fbx + r21 * fby + r22 * fbz - sp * vz + fz) / m + self._g

        # 3. rotation: Euler's equations with diagonal inertia, then the exact exponential map
        ixx, iyy, izz = self._ixx, self._iyy, self._izz
        ox, oy, oz = (ox + dt_s * (mx - (izz - iyy) * oy * oz) / ixx,
                      oy + dt_s * (my - (ixx - izz) * oz * ox) / iyy,
                      oz + dt_s * (mz - (iyy - ixx) * ox * oy) / izz)
        self._q = _quat_step(qw, qx, qy, qz, ox, oy, oz, dt_s)

        # 4. translation (trapezoidal position update)
        nvx, nvy, nvz = vx + ax * dt_s, vy + ay * dt_s, vz + az * dt_s
        px, py, pz = self._p
        pz += 0.5 * (vz + nvz) * dt_s

        # 5. floor contact
        on_ground = False
        floor_pz = floor_z_ned_m - self._h
        if pz >= floor_pz:
            pz = floor_pz
            if nvz >= 0.0:
                on_ground = True
                dvn = nvz  # velocity removed by the normal impulse (m/s)
                nvz = 0.0
                budget = self._mu * dvn  # Coulomb: friction impulse <= mu * normal impulse
                vh = math.hypot(nvx, nvy)
                if vh <= budget:
                    nvx = nvy = 0.0
                else:
                    k = 1.0 - budget / vh
                    nvx *= k
                    nvy *= k
                if dvn > 0.0:
                    # weight on the gear: it holds the airframe level and resists yaw
                    ox = oy = 0.0
                    yaw_budget = budget * m * self._rg / izz
                    oz = 0.0 if abs(oz) <= yaw_budget else oz - math.copysign(yaw_budget, oz)
                    self._q = _level(self._q)
        self._on_ground = on_ground
        self._w = [ox, oy, oz]
        px += 0.5 * (vx + nvx) * dt_s  # after friction, so a vehicle held by it does not creep
        py += 0.5 * (vy + nvy) * dt_s

        # 6. specific force = non-gravitational acceleration (contact included), in the new body frame
        inv = 1.0 / dt_s
        sx, sy, sz = (nvx - vx) * inv, (nvy - vy) * inv, (nvz - vz) * inv - self._g
        self._v = [nvx, nvy, nvz]
        self._p = [px, py, pz]
        bx, by, bz = _to_body(self._q, sx, sy, sz)
        a = self._sf_sum
        a[0] += bx * dt_s
        a[1] += by * dt_s
        a[2] += bz * dt_s
        self._sf_dt += dt_s
        return QuadrotorState(np.array(self._p), np.array(self._v), np.array(self._q), np.array(self._w),
                              np.array(r), on_ground)

    def apply_contact(self, normal_ned, depth_m: float, restitution: float = 0.0, friction: float = 0.0) -> float:
        """Resolve a contact with a wall, ceiling, floor or obstacle (``contact.py`` finds them).

        Moves the body ``depth_m`` (m, >= 0) along ``normal_ned`` (unit, NED, from the surface
        towards the vehicle) out of the surface; when it moves into it (``v . n < 0``), the normal
        velocity is reversed and scaled by ``restitution`` (0..1) and Coulomb friction takes at most
        ``friction`` times the normal speed change off the tangential velocity. The velocity change
        is an impulse the accelerometer measures (it enters :attr:`specific_force_frd_m_s2`); the
        position change is not (the contact is resolved as if it had begun on time). Returns the
        approach speed into the surface (m/s, >= 0)."""
        nx, ny, nz = _vec(normal_ned, 3, "normal_ned")
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        if not (math.isfinite(nn) and nn > 1e-9):
            raise ValueError(f"normal_ned must be a finite non-zero vector, got {normal_ned!r}")
        if not (depth_m >= 0.0 and math.isfinite(depth_m)):
            raise ValueError(f"depth_m must be >= 0 and finite, got {depth_m!r}")
        nx, ny, nz = nx / nn, ny / nn, nz / nn
        p = self._p
        self._p = [p[0] + nx * depth_m, p[1] + ny * depth_m, p[2] + nz * depth_m]
        vx, vy, vz = self._v
        vn = vx * nx + vy * ny + vz * nz
        if vn >= 0.0:
            return 0.0
        dvn = -(1.0 + restitution) * vn  # normal speed change (> 0)
        tx, ty, tz = vx - vn * nx, vy - vn * ny, vz - vn * nz
        vt = math.sqrt(tx * tx + ty * ty + tz * tz)
        k = max(0.0, 1.0 - friction * dvn / vt) if vt > 1e-12 else 0.0
        nvx, nvy, nvz = tx * k - restitution * vn * nx, ty * k - restitution * vn * ny, tz * k - restitution * vn * nz
        bx, by, bz = _to_body(self._q, nvx - vx, nvy - vy, nvz - vz)
        a = self._sf_sum
        a[0] += bx
        a[1] += by
        a[2] += bz
        self._v = [nvx, nvy, nvz]
        return -vn

    def _gravity_reaction(self) -> list[float]:
        return _to_body(self._q, 0.0, 0.0, -self._g)


def _quat_step(qw, qx, qy, qz, ox, oy, oz, dt):
    """q * exp(omega dt / 2) (body rates), renormalised, as a list."""
    n = math.sqrt(ox * ox + oy * oy + oz * oz)
    half = 0.5 * n * dt
    if half < 1e-9:
        c, k = 1.0, 0.5 * dt
    else:
        c, k = math.cos(half), math.sin(half) / n
    dw, dx, dy, dz = c, k * ox, k * oy, k * oz
    w = qw * dw - qx * dx - qy * dy - qz * dz
    x = qw * dx + qx * dw + qy * dz - qz * dy
    y = qw * dy - qx * dz + qy * dw + qz * dx
    z = qw * dz + qx * dy - qy * dx + qz * dw
    s = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    return [w * s, x * s, y * s, z * s]


def _level(q):
    """The yaw-only quaternion with the same heading as q (ZYX yaw kept, roll = pitch = 0)."""
    qw, qx, qy, qz = q
    if qx == 0.0 and qy == 0.0:
        return q
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return [math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)]


def _to_body(q, x, y, z):
    """R(q)^T @ (x, y, z): a world vector in the body frame, as a list."""
    qw, qx, qy, qz = q
    return [
        (1.0 - 2.0 * (qy * qy + qz * qz)) * x + 2.0 * (qx * qy + qw * qz) * y + 2.0 * (qx * qz - qw * qy) * z,
        2.0 * (qx * qy - qw * qz) * x + (1.0 - 2.0 * (qx * qx + qz * qz)) * y + 2.0 * (qy * qz + qw * qx) * z,
        2.0 * (qx * qz + qw * qy) * x + 2.0 * (qy * qz - qw * qx) * y + (1.0 - 2.0 * (qx * qx + qy * qy)) * z,
    ]


def airframe_drag_ned(params: QuadrotorParams, q, v_air_ned, rotor_speed_rad_s) -> np.ndarray:
    """Drag force (N, NED) of the model above for an air-relative velocity ``v_air_ned`` (m/s):
    rotor drag on the body-horizontal part (scaled by the summed rotor speed) plus quadratic drag."""
    qw, qx, qy, qz = (float(x) for x in q)
    vx, vy, vz = (float(x) for x in v_air_ned)
    kd = params.rotor_drag_n_s_m_rad * float(sum(rotor_speed_rad_s))
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz); r01 = 2.0 * (qx * qy - qw * qz)
    r10 = 2.0 * (qx * qy + qw * qz); r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r20 = 2.0 * (qx * qz - qw * qy); r21 = 2.0 * (qy * qz + qw * qx)
    bx = -kd * (r00 * vx + r10 * vy + r20 * vz)
    by = -kd * (r01 * vx + r11 * vy + r21 * vz)
    sp = params.airframe_drag_n_s2_m2 * math.sqrt(vx * vx + vy * vy + vz * vz)
    return np.array([r00 * bx + r01 * by - sp * vx, r10 * bx + r11 * by - sp * vy, r20 * bx + r21 * by - sp * vz])
