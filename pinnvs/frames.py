"""Frames, rotations and quaternions: the one place where frame conventions live.

Conventions (see ROADMAP "flight-log schema"):

* world frame **ENU** (x east, y north, z up); body frame **FLU** (x forward, y left, z up);
* quaternions are body-to-world, **scalar first** ``(qw, qx, qy, qz)``;
* Euler angles are Z-Y-X (yaw psi, pitch theta, roll phi): ``R = Rz(psi) Ry(theta) Rx(phi)``;
* PX4 uses world **NED** and body **FRD**; :func:`enu_to_ned`, :func:`flu_to_frd` and
  :func:`quat_enu_flu_to_ned_frd` are the only conversions between the two.

All functions take NumPy arrays; those marked *batched* accept a leading axis.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "quat_normalize", "quat_multiply", "quat_conjugate", "quat_to_rotmat", "rotmat_to_quat",
    "zyx_rotation", "euler_to_rotmat", "rotmat_to_euler", "euler_to_quat", "quat_to_euler", "skew",
    "ENU_TO_NED", "FLU_TO_FRD", "enu_to_ned", "ned_to_enu", "flu_to_frd", "frd_to_flu",
    "quat_enu_flu_to_ned_frd", "quat_ned_frd_to_enu_flu",
]


def skew(w: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[w]x`` with ``skew(w) @ v == cross(w, v)``."""
    wx, wy, wz = np.asarray(w, dtype=float)
    return np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with non-negative scalar part (batched)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p * q`` of scalar-first quaternions (batched)."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ], axis=-1)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion), batched."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix ``R`` (body-to-world for our quaternions), batched: ``(..., 3, 3)``."""
    q = quat_normalize(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], axis=-1)
    return R.reshape(q.shape[:-1] + (3, 3))


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (scalar first, ``qw >= 0``) of a rotation matrix (single matrix)."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    return quat_normalize(np.array(q))


def zyx_rotation(cos, sin, phi, theta, psi) -> list[list]:
    """``R = Rz(psi) Ry(theta) Rx(phi)`` as a nested list, for any array library.

    The one place of the Z-Y-X rotation: ``cos``/``sin`` are the library's functions (NumPy,
    CasADi, torch), so the same formula serves :func:`euler_to_rotmat` and the symbolic models
    (:func:`pinnvs.augmented.rotation_world_body`).
    """
    cf, sf = cos(phi), sin(phi)
    ct, st = cos(theta), sin(theta)
    cp, sp = cos(psi), sin(psi)
    return [[cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
            [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
            [-st, ct * sf, ct * cf]]


def euler_to_rotmat(phi: float, theta: float, psi: float) -> np.ndarray:
    """``R = Rz(psi) Ry(theta) Rx(phi)`` (roll phi, pitch theta, yaw psi) [rad], body->world."""
    return np.array(zyx_rotation(np.cos, np.sin, phi, theta, psi), dtype=float)


def rotmat_to_euler(R: np.ndarray) -> np.ndarray:
    """Z-Y-X Euler angles ``(phi, theta, psi)`` [rad] of a rotation matrix, batched."""
    R = np.asarray(R, dtype=float)
    phi = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    theta = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    psi = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([phi, theta, psi], axis=-1)


def euler_to_quat(phi: float, theta: float, psi: float) -> np.ndarray:
    """Quaternion of Z-Y-X Euler angles [rad]."""
    return rotmat_to_quat(euler_to_rotmat(phi, theta, psi))


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """Z-Y-X Euler angles ``(phi, theta, psi)`` [rad] of a quaternion, batched."""
    return rotmat_to_euler(quat_to_rotmat(q))


def rotation_xyz(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """``Rx(roll) Ry(pitch) Rz(yaw)`` about a frame's own x, y, z axes (a camera mount's
    small rotation, :class:`pinnvs.effects.catalog.CameraTilt`), (3, 3)."""
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rx @ Ry @ Rz


__all__.append("rotation_xyz")


# --- ENU/FLU <-> NED/FRD (PX4) ------------------------------------------------------------
#: Maps ENU world vectors to NED: (e, n, u) -> (n, e, -u). It is its own inverse.
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: Maps FLU body vectors to FRD: (f, l, u) -> (f, -l, -u). It is its own inverse.
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


def enu_to_ned(v_enu: np.ndarray) -> np.ndarray:
    """World vector ENU -> NED (batched)."""
    return np.asarray(v_enu, dtype=float) @ ENU_TO_NED.T


def ned_to_enu(v_ned: np.ndarray) -> np.ndarray:
    """World vector NED -> ENU (batched)."""
    return np.asarray(v_ned, dtype=float) @ ENU_TO_NED.T


def flu_to_frd(v_flu: np.ndarray) -> np.ndarray:
    """Body vector FLU -> FRD (batched)."""
    return np.asarray(v_flu, dtype=float) @ FLU_TO_FRD.T


def frd_to_flu(v_frd: np.ndarray) -> np.ndarray:
    """Body vector FRD -> FLU (batched)."""
    return np.asarray(v_frd, dtype=float) @ FLU_TO_FRD.T


def quat_enu_flu_to_ned_frd(q_enu_flu: np.ndarray) -> np.ndarray:
    """Body(FLU)-to-world(ENU) quaternion -> body(FRD)-to-world(NED) quaternion (PX4's).

    ``R_ned_frd = ENU_TO_NED @ R_enu_flu @ FLU_TO_FRD``.
    """
    R = quat_to_rotmat(q_enu_flu)
    return rotmat_to_quat(ENU_TO_NED @ R @ FLU_TO_FRD)


def quat_ned_frd_to_enu_flu(q_ned_frd: np.ndarray) -> np.ndarray:
    """Inverse of :func:`quat_enu_flu_to_ned_frd`."""
    R = quat_to_rotmat(q_ned_frd)
    return rotmat_to_quat(ENU_TO_NED @ R @ FLU_TO_FRD)


# --- the downward camera -------------------------------------------------------------------
#: Camera-to-body rotation of the nominal downward camera (columns: camera axes in FLU).
#: Camera frame: z_c along the optical axis (down at hover), x_c along image u (to the
#: vehicle's right, body -y), y_c along image v (towards the vehicle's tail, body -x). So the
#: top of the image points forward. Right-handed: x_c x y_c = z_c.
R_BODY_CAM_NOMINAL = np.array([[0.0, -1.0, 0.0],
                               [-1.0, 0.0, 0.0],
                               [0.0, 0.0, -1.0]])
__all__.append("R_BODY_CAM_NOMINAL")
