"""The PID loops linearised about hover and checked with python-control.

Each loop is a transfer function per axis, in the units the gains are written in
(:mod:`pinnvs.control.attitude`, :mod:`pinnvs.control.pid`):

* **rate loop** (roll/pitch/yaw): plant ``1/s`` (angular acceleration -> rate, after the
  controller's ``J`` scaling), PI controller ``K_p + K_i/s``, one inner-loop period of
  computation delay (first-order Pade) -> :func:`rate_loop`;
* **attitude loop**: ``K_att`` around the closed rate loop, integrator ``1/s`` -> :func:`attitude_loop`;
* **horizontal position loop**: ``g`` times the closed attitude loop (small-angle: ``a = g theta``)
  then ``1/s^2``, PD(+I) on position with the 50 Hz outer-loop delay -> :func:`position_loop`;
* **altitude loop**: ``1/s^2`` with PID and the outer-loop delay -> :func:`altitude_loop`.

:func:`loop_report` gives the margins (upper and, for the conditionally stable altitude
loop, lower gain margin [dB], phase margin [deg], crossover [rad/s]) and the closed-loop
step's rise time, overshoot and settling time of every loop.
"""
from __future__ import annotations

import math

import control as ct
import numpy as np

from ..params import LOOP_RATES, TABLE_I, LoopRates, MultirotorParams
from .attitude import DEFAULT_ATTITUDE_GAINS, AttitudeGains
from .pid import DEFAULT_POSITION_GAINS, PositionGains

__all__ = ["delay", "rate_loop", "attitude_loop", "position_loop", "altitude_loop",
           "gain_margins_dB", "loop_report"]

_S = ct.tf("s")


def delay(seconds: float, order: int = 1) -> ct.TransferFunction:
    """Pade approximation of a pure delay [s]."""
    num, den = ct.pade(seconds, order)
    return ct.tf(num, den)


def rate_loop(axis: int = 0, gains: AttitudeGains = DEFAULT_ATTITUDE_GAINS,
              rates: LoopRates = LOOP_RATES) -> ct.TransferFunction:
    """Open rate loop ``L(s) = (K_p + K_i/s) e^{-sT} / s`` of one body axis."""
    C = gains.k_rate_p[axis] + gains.k_rate_i[axis] / _S
    return C * delay(1.0 / rates.inner_hz) / _S


def attitude_loop(axis: int = 0, gains: AttitudeGains = DEFAULT_ATTITUDE_GAINS,
                  rates: LoopRates = LOOP_RATES) -> ct.TransferFunction:
    """Open attitude loop ``K_att T_rate(s) / s``."""
    T_rate = ct.feedback(rate_loop(axis, gains, rates), 1)
    return gains.k_att[axis] * T_rate / _S


def position_loop(gains: PositionGains = DEFAULT_POSITION_GAINS,
                  att_gains: AttitudeGains = DEFAULT_ATTITUDE_GAINS,
                  rates: LoopRates = LOOP_RATES,
                  params: MultirotorParams = TABLE_I) -> ct.TransferFunction:
    """Open horizontal position loop: PID -> (a_des / g = theta_des) -> T_att -> g / s^2."""
    T_att = ct.feedback(attitude_loop(1, att_gains, rates), 1)
    C = gains.kp_xy + gains.kd_xy * _S + gains.ki_xy / _S
    return C * delay(1.0 / rates.outer_hz) * T_att / _S ** 2


def altitude_loop(gains: PositionGains = DEFAULT_POSITION_GAINS,
                  rates: LoopRates = LOOP_RATES) -> ct.TransferFunction:
    """Open altitude loop: PID -> acceleration -> 1/s^2 (thrust inversion is exact)."""
    C = gains.kp_z + gains.kd_z * _S + gains.ki_z / _S
    return C * delay(1.0 / rates.outer_hz) / _S ** 2


def _step_info(L: ct.TransferFunction) -> dict:
    """Rise time, overshoot and 2 % settling time of the closed loop's unit step.

    The step is simulated for 10 time constants of the slowest closed-loop pole (a PI's
    zero leaves a slow pole with a small residue, whose tail python-control's default
    horizon cuts off: that was the NaN settling time of the rate loops).
    """
    T = ct.feedback(L, 1)
    slowest = min(abs(float(np.real(p))) for p in ct.poles(T))
    t = np.linspace(0.0, 10.0 / max(slowest, 1e-3), 20001)
    info = ct.step_info(T, T=t)
    return {"rise_time_s": float(info["RiseTime"]), "overshoot_pct": float(info["Overshoot"]),
            "settling_time_s": float(info["SettlingTime"])}


def gain_margins_dB(L: ct.TransferFunction) -> tuple[float, float]:
    """``(upper, lower)`` gain margins [dB] of an open loop ``L`` stable in closed loop.

    ``upper`` (> 0 dB): how much the loop gain may *grow* before instability (the phase
    crossover above the gain crossover); ``inf`` if there is none. ``lower`` (< 0 dB): how
    much it may *fall* (a phase crossover below the gain crossover: a *conditionally stable*
    loop, e.g. PID around a double integrator, whose phase starts at -270 deg); ``-inf`` if
    there is none. ``control.margin`` reports only the smaller of the two in magnitude, which
    is how the altitude loop's "gain margin -24.7 dB" arose.
    """
    gms, _, _, wgs, _, _ = ct.stability_margins(L, returnall=True)
    wc = float(ct.margin(L)[3])
    up, low = math.inf, -math.inf
    for gm, wg in zip(np.atleast_1d(gms), np.atleast_1d(wgs)):
        if not (np.isfinite(gm) and gm > 0):
            continue
        db = 20.0 * math.log10(float(gm))
        if wg > wc and db > 0:
            up = min(up, db)
        elif wg < wc and db < 0:
            low = max(low, db)
    return up, low


def loop_report(att_gains: AttitudeGains = DEFAULT_ATTITUDE_GAINS,
                pos_gains: PositionGains = DEFAULT_POSITION_GAINS,
                rates: LoopRates = LOOP_RATES) -> dict[str, dict]:
    """Margins and step-response figures of every loop: ``{loop: {gm_dB, gm_low_dB, pm_deg,
    wc_rad_s, rise_time_s, overshoot_pct, settling_time_s}}``.

    ``gm_dB`` is the upper gain margin, ``gm_low_dB`` the lower one (``-inf`` unless the loop
    is conditionally stable), see :func:`gain_margins_dB`; ``pm_deg`` the phase margin at the
    gain crossover ``wc_rad_s``.
    """
    loops = {
        "rate roll/pitch": rate_loop(0, att_gains, rates),
        "rate yaw": rate_loop(2, att_gains, rates),
        "attitude roll/pitch": attitude_loop(0, att_gains, rates),
        "attitude yaw": attitude_loop(2, att_gains, rates),
        "position xy": position_loop(pos_gains, att_gains, rates),
        "altitude z": altitude_loop(pos_gains, rates),
    }
    out = {}
    for name, L in loops.items():
        _, pm, _, wcp = ct.margin(L)
        up, low = gain_margins_dB(L)
        out[name] = {"gm_dB": up, "gm_low_dB": low, "pm_deg": float(pm), "wc_rad_s": float(wcp),
                     **_step_info(L)}
    return out
