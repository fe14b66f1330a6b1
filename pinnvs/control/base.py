"""The controller plug-in interface (READY): observations in, commands out.

A controller sees only what a real vehicle measures: :class:`Observation` holds the state
estimate, the image features with their visibility flag, the range, and the *nominal* camera
and vehicle a designer would know (never an effect's parameters or the simulator's truth).
It answers with a :class:`Command` at its own rate (``rate_hz``, the 50 Hz outer loop by
default): collective thrust plus exactly one of

* an attitude setpoint ``q_des_wb`` (+ optional ``yaw_rate_des``) -> the runner's 250 Hz
  :class:`~pinnvs.control.attitude.AttitudeController` makes the moments;
* a body-rate setpoint ``w_des_body`` -> the 250 Hz :class:`~pinnvs.control.attitude.RateController`;
* body moments ``moments_body_Nm`` directly (e.g. an NMPC that outputs all six inputs).

::

    class MyController(Controller):
        rate_hz = 50.0
        def reset(self): ...
        def update(self, obs: Observation) -> Command: ...
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..params import TABLE_I, MultirotorParams

__all__ = ["Observation", "Command", "Controller"]


@dataclass
class Observation:
    """What the controller may know at time ``t`` (SI units, world ENU, body FLU).

    Attributes:
        t: time [s].
        p_world, v_world: position [m] and velocity [m/s] estimate, (3,).
        q_wb: body-to-world unit quaternion estimate, scalar first, (4,).
        w_body: body rate [rad/s], (3,).
        uv_px: the marker's four corners (4, 2) [px] relative to the principal point, from the
            latest camera frame; NaN when not visible.
        visible: the latest camera frame found the marker.
        image_t: time the latest camera frame was taken [s].
        range_m: range sensor reading along body -z [m] (NaN: no return).
        params: the vehicle's *nominal* parameters (Table I), what the designer was told.
        t_body_cam_m: nominal camera position in the body frame [m] (the mount's drawing).
    """

    t: float
    p_world: np.ndarray
    v_world: np.ndarray
    q_wb: np.ndarray
    w_body: np.ndarray
    uv_px: np.ndarray
    visible: bool
    image_t: float
    range_m: float
    params: MultirotorParams = TABLE_I
    t_body_cam_m: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass
class Command:
    """A controller's output: thrust [N] and one of attitude / rate / moment setpoints.

    Attributes:
        thrust_N: collective thrust along body +z [N].
        q_des_wb: desired body-to-world quaternion (4,), scalar first.
        yaw_rate_des: yaw-rate feed-forward [rad/s] with ``q_des_wb``.
        w_des_body: desired body rate (3,) [rad/s].
        moments_body_Nm: body moments (3,) [N m] (bypass the inner loop).
        info: anything the controller wants logged for debugging (not read by the runner).
    """

    thrust_N: float
    q_des_wb: np.ndarray | None = None
    yaw_rate_des: float | None = None
    w_des_body: np.ndarray | None = None
    moments_body_Nm: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if ((self.q_des_wb is None) + (self.w_des_body is None)
                + (self.moments_body_Nm is None)) != 2:   # exactly one given
            raise ValueError("a Command needs exactly one of q_des_wb, w_des_body, "
                             "moments_body_Nm")


class Controller:
    """Base class of closed-loop controllers (see the module docstring)."""

    #: how often :meth:`update` is called [Hz] (the outer loop)
    rate_hz: float = 50.0
    #: short name recorded in the log's sidecar
    name: str = "controller"

    def reset(self) -> None:
        """Forget all internal state (called at the start of every flight)."""

    def update(self, obs: Observation) -> Command:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def finished(self) -> bool:
        """True when the task is over (e.g. landed); the runner then stops soon after."""
        return False
