"""The inner loop at 250 Hz (READY): P on attitude, PI on body rate, PX4's structure.

Rate loop (:class:`RateController`), per axis, in angular-acceleration units and then scaled
by the *nominal* inertia J (Table I) with the gyroscopic term of Eq. 4's ``f_i``:

    alpha_cmd = K_p (w_des - w) + K_i int (w_des - w) dt - K_d d/dt w
    M = J alpha_cmd + w x (J w)                                         [N m]

Attitude loop (:class:`AttitudeController`): the error quaternion ``q_e = q^-1 q_des`` (body
frame) gives ``w_des = 2 K_att sign(q_e,w) q_e,xyz`` [rad/s] (+ yaw-rate feed-forward),
limited to ``rate_max``. The gains are chosen and checked in :mod:`pinnvs.control.design`
(phase margin, gain margin, step response of the linearised loops).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import LOOP_RATES, TABLE_I, LoopRates, MultirotorParams

__all__ = ["AttitudeGains", "RateController", "AttitudeController", "DEFAULT_ATTITUDE_GAINS"]


@dataclass(frozen=True)
class AttitudeGains:
    """Gains of the inner loops, per body axis (roll, pitch, yaw).

    Attributes:
        k_att: attitude error -> rate setpoint [1/s].
        k_rate_p: rate error -> angular acceleration [1/s].
        k_rate_i: integral of rate error -> angular acceleration [1/s^2].
        k_rate_d: angular acceleration feedback [-] (derivative on measurement).
        rate_max: rate setpoint limit [rad/s].
        i_max: limit of the integral term [rad/s^2].
    """

    k_att: tuple[float, float, float] = (6.0, 6.0, 3.0)
    k_rate_p: tuple[float, float, float] = (28.0, 28.0, 12.0)
    k_rate_i: tuple[float, float, float] = (40.0, 40.0, 10.0)
    k_rate_d: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rate_max: tuple[float, float, float] = (3.5, 3.5, 1.5)
    i_max: tuple[float, float, float] = (20.0, 20.0, 5.0)


DEFAULT_ATTITUDE_GAINS = AttitudeGains()


class RateController:
    """PI(D) body-rate controller -> body moments [N m] (call at ``rates.inner_hz``).

    Written with Python floats: it runs 250 times per simulated second.

    Args:
        params: nominal vehicle (its inertia scales the moments).
        rates: loop rates (the integrator's step is ``1 / rates.inner_hz``).
        gains: :class:`AttitudeGains`.
    """

    def __init__(self, params: MultirotorParams = TABLE_I, rates: LoopRates = LOOP_RATES,
                 gains: AttitudeGains = DEFAULT_ATTITUDE_GAINS):
        self.params, self.rates, self.gains = params, rates, gains
        self.dt = 1.0 / rates.inner_hz
        self._J = tuple(float(j) for j in params.inertia_kgm2)
        # the gains as plain floats, once (the dataclass is frozen): attribute and tuple
        # look-ups are most of the cost of a 3-axis PI at this size
        self._kp = tuple(float(k) for k in gains.k_rate_p)
        self._ki = tuple(float(k) for k in gains.k_rate_i)
        self._kd = tuple(float(k) for k in gains.k_rate_d)
        self._imax = tuple(float(k) for k in gains.i_max)
        self.reset()

    def reset(self) -> None:
        self._integral = [0.0, 0.0, 0.0]
        self._w_prev: tuple[float, float, float] | None = None

    def moments_f(self, wx: float, wy: float, wz: float, wdx: float, wdy: float, wdz: float
                  ) -> tuple[float, float, float]:
        """:meth:`moments` on floats: ``(M_x, M_y, M_z)`` [N m]."""
        dt, I = self.dt, self._integral
        kpx, kpy, kpz = self._kp
        kix, kiy, kiz = self._ki
        lx, ly, lz = self._imax
        ex, ey, ez = wdx - wx, wdy - wy, wdz - wz
        ix = I[0] + kix * ex * dt         # integral of the rate error, clipped at i_max
        ix = -lx if ix < -lx else (lx if ix > lx else ix)
        iy = I[1] + kiy * ey * dt
        iy = -ly if iy < -ly else (ly if iy > ly else iy)
        iz = I[2] + kiz * ez * dt
        iz = -lz if iz < -lz else (lz if iz > lz else iz)
        I[0], I[1], I[2] = ix, iy, iz
        ax, ay, az = kpx * ex + ix, kpy * ey + iy, kpz * ez + iz
        w_prev = self._w_prev
        if w_prev is not None:   # derivative on the measurement (off by default)
            kdx, kdy, kdz = self._kd
            if kdx:
                ax -= kdx * (wx - w_prev[0]) / dt
            if kdy:
                ay -= kdy * (wy - w_prev[1]) / dt
            if kdz:
                az -= kdz * (wz - w_prev[2]) / dt
        self._w_prev = (wx, wy, wz)
        Jx, Jy, Jz = self._J
        # M = J alpha + w x (J w)
        return (Jx * ax + wy * Jz * wz - wz * Jy * wy,
                Jy * ay + wz * Jx * wx - wx * Jz * wz,
                Jz * az + wx * Jy * wy - wy * Jx * wx)

    def moments(self, w_body, w_des_body) -> np.ndarray:
        """Body moments (3,) [N m] from the body rate and its setpoint (3,) [rad/s]."""
        wx, wy, wz = (float(v) for v in w_body)
        a, b, c = (float(v) for v in w_des_body)
        return np.array(self.moments_f(wx, wy, wz, a, b, c))


class AttitudeController:
    """Attitude P -> :class:`RateController` (the 250 Hz inner loop) -> body moments [N m].

    >>> import numpy as np
    >>> c = AttitudeController()
    >>> q = np.array([1.0, 0, 0, 0])
    >>> np.allclose(c.moments(q, np.zeros(3), q), 0)
    True
    """

    def __init__(self, params: MultirotorParams = TABLE_I, rates: LoopRates = LOOP_RATES,
                 gains: AttitudeGains = DEFAULT_ATTITUDE_GAINS):
        self.params, self.rates, self.gains = params, rates, gains
        self.rate = RateController(params, rates, gains)
        self._k_att = tuple(float(k) for k in gains.k_att)
        self._rate_max = tuple(float(k) for k in gains.rate_max)

    def reset(self) -> None:
        self.rate.reset()

    def rate_setpoint_f(self, q_wb, q_des_wb, yaw_rate_des: float | None = None
                        ) -> tuple[float, float, float]:
        """Body-rate setpoint [rad/s] from the attitude error (floats)."""
        w0, x0, y0, z0 = q_wb
        w1, x1, y1, z1 = q_des_wb
        # q_e = conj(q) * q_des (Hamilton product, scalar first)
        ew = w0 * w1 + x0 * x1 + y0 * y1 + z0 * z1
        ex = w0 * x1 - x0 * w1 - y0 * z1 + z0 * y1
        ey = w0 * y1 + x0 * z1 - y0 * w1 - z0 * x1
        ez = w0 * z1 - x0 * y1 + y0 * x1 - z0 * w1
        s = 2.0 if ew >= 0 else -2.0
        kx, ky, kz = self._k_att
        lx, ly, lz = self._rate_max
        wdx, wdy, wdz = kx * s * ex, ky * s * ey, kz * s * ez
        if yaw_rate_des:
            # yaw rate about the world z axis, expressed in the body frame (R^T e_3)
            wdx += yaw_rate_des * 2 * (x0 * z0 - w0 * y0)
            wdy += yaw_rate_des * 2 * (y0 * z0 + w0 * x0)
            wdz += yaw_rate_des * (1 - 2 * (x0 * x0 + y0 * y0))
        return (-lx if wdx < -lx else (lx if wdx > lx else wdx),
                -ly if wdy < -ly else (ly if wdy > ly else wdy),
                -lz if wdz < -lz else (lz if wdz > lz else wdz))

    def rate_setpoint(self, q_wb, q_des_wb, yaw_rate_des: float | None = None) -> np.ndarray:
        """Body-rate setpoint (3,) [rad/s] from the attitude error."""
        return np.array(self.rate_setpoint_f([float(v) for v in q_wb],
                                             [float(v) for v in q_des_wb], yaw_rate_des))

    def moments_f(self, q_wb, w_body, q_des_wb, yaw_rate_des: float | None = None
                  ) -> tuple[float, float, float]:
        """:meth:`moments` on sequences of floats (the closed loop's fast path)."""
        a, b, c = self.rate_setpoint_f(q_wb, q_des_wb, yaw_rate_des)
        return self.rate.moments_f(w_body[0], w_body[1], w_body[2], a, b, c)

    def moments(self, q_wb, w_body, q_des_wb, yaw_rate_des: float | None = None) -> np.ndarray:
        """Body moments (3,) [N m] driving attitude ``q_wb`` to ``q_des_wb``."""
        return np.array(self.moments_f([float(v) for v in q_wb], [float(v) for v in w_body],
                                       [float(v) for v in q_des_wb], yaw_rate_des))
