"""Rotation maths shared by the simulator and the companion (pure numpy).

Conventions (as PX4):
- World frame NED (x north, y east, z down), body frame FRD (x forward, y right, z down).
- Quaternions are ``[w, x, y, z]`` (Hamilton), rotating body vectors into the world:
  ``v_world = R(q) @ v_body``.
- Euler angles are ZYX (yaw psi, then pitch theta, then roll phi): ``R = Rz(psi) Ry(theta) Rx(phi)``.
"""

from __future__ import annotations

import numpy as np


# a camera's optical frame axes in the body frame FRD (columns: x right, y down, z forward)
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def wrap_angle(a):
    """Wrap an angle (rad, scalar or array) into [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def euler_to_rot(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """ZYX Euler angles (rad) to the 3x3 rotation matrix body->world."""
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rot_to_euler(R: np.ndarray) -> tuple[float, float, float]:
    """3x3 rotation body->world to ZYX Euler angles (roll, pitch, yaw) in rad."""
    pitch = -np.arcsin(np.clip(R[2, 0], -1.0, 1.0))
    roll = np.arctan2(R[2, 1], R[2, 2])
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return float(roll), float(pitch), float(yaw)


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Unit quaternion [w, x, y, z] to the rotation matrix body->world."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix to the unit quaternion [w, x, y, z] with w >= 0 (Shepperd's method)."""
    t = np.trace(R)
    if t > 0:
        s = 2.0 * np.sqrt(1.0 + t)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def euler_to_quat(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """ZYX Euler angles (rad) to the quaternion [w, x, y, z]."""
    return rot_to_quat(euler_to_rot(roll_rad, pitch_rad, yaw_rad))


def quat_to_euler(q: np.ndarray) -> tuple[float, float, float]:
    """Quaternion [w, x, y, z] to ZYX Euler angles (roll, pitch, yaw) in rad."""
    return rot_to_euler(quat_to_rot(q))


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a*b of quaternions [w, x, y, z]."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_integrate(q: np.ndarray, omega_body_rad_s: np.ndarray, dt_s: float) -> np.ndarray:
    """Advance q by a constant body rate over dt (exact exponential map), renormalised."""
    w = np.asarray(omega_body_rad_s, dtype=float)
    angle = np.linalg.norm(w) * dt_s
    if angle < 1e-12:
        dq = np.array([1.0, 0.5 * w[0] * dt_s, 0.5 * w[1] * dt_s, 0.5 * w[2] * dt_s])
    else:
        axis = w / np.linalg.norm(w)
        dq = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])
    out = quat_multiply(q, dq)
    return out / np.linalg.norm(out)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: skew(a) @ b == cross(a, b)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def se2_compose(a, b):
    """Compose 2-D poses (x, y, theta): a (+) b, b expressed in a's frame."""
    ax, ay, at = a
    bx, by, bt = b
    c, s = np.cos(at), np.sin(at)
    return np.array([ax + c * bx - s * by, ay + s * bx + c * by, float(wrap_angle(at + bt))])


def se2_inverse(a):
    """Inverse of a 2-D pose (x, y, theta)."""
    ax, ay, at = a
    c, s = np.cos(at), np.sin(at)
    return np.array([-c * ax - s * ay, s * ax - c * ay, float(wrap_angle(-at))])


def se2_between(a, b):
    """Pose of b in the frame of a: a^-1 (+) b."""
    return se2_compose(se2_inverse(a), b)
