"""PX4's offboard rules as a pure state machine (no sockets, no simulator, time passed in).

What PX4 (v1.14+) does, and what :class:`Commander` keeps:

* **Proof of life.** Any offboard setpoint (here ``SET_ATTITUDE_TARGET``) counts as the
  companion's proof of life. The stream is *alive* while setpoints keep coming at >= 2 Hz
  (no gap longer than ``1 / OFFBOARD_MIN_RATE_HZ`` = 0.5 s).
* **Engaging offboard.** A request to switch to OFFBOARD is accepted only when the stream is
  alive and has been for more than ``COM_OF_ENGAGE_T`` = 1 s ("PX4 enables offboard control
  only after receiving the signal for more than a second"); else it is refused with
  ``MAV_RESULT_TEMPORARILY_REJECTED``, which is what PX4's commander answers to a mode
  change it denies. Arming while in OFFBOARD needs the same.
* **Offboard loss.** In OFFBOARD, no setpoint for more than ``COM_OF_LOSS_T`` (PX4 default
  1 s) triggers the offboard-loss failsafe: HOLD (hover where it is) for ``COM_FAIL_ACT_T``
  (PX4 default 5 s), then LAND (``COM_OBL_RC_ACT`` = Land; we model no RC). The failsafe
  does not hand control back by itself: the companion must stream again and request
  OFFBOARD again (or send another mode command).
* **Landing.** Once landed (the caller says so), the vehicle disarms after
  ``COM_DISARM_LAND`` (PX4 default 2 s).

Time ``t`` is the autopilot's clock [s] (the simulator's time), passed to every call, so the
rules are deterministic and tested without sockets.

Not modelled: RC, geofence, battery, data-link loss (PX4's ``NAV_DLL_ACT`` defaults to off),
pre-arm sensor checks.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field

from .conventions import Px4Mode

__all__ = ["CommandResult", "Px4Timing", "Commander"]


class CommandResult(enum.IntEnum):
    """``MAV_RESULT`` values (MAVLink common.xml)."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


@dataclass(frozen=True)
class Px4Timing:
    """PX4 parameters of the offboard rules [s, Hz], with PX4's defaults.

    Attributes:
        offboard_min_rate_hz: the proof-of-life rate below which the stream counts as gone.
        com_of_engage_t: how long the stream must have been alive before OFFBOARD engages.
        com_of_loss_t: ``COM_OF_LOSS_T``, setpoint silence that triggers the failsafe.
        com_fail_act_t: ``COM_FAIL_ACT_T``, hold time before the failsafe action (land).
        com_disarm_land: ``COM_DISARM_LAND``, time on the ground before auto-disarm.
    """

    offboard_min_rate_hz: float = 2.0
    com_of_engage_t: float = 1.0
    com_of_loss_t: float = 1.0
    com_fail_act_t: float = 5.0
    com_disarm_land: float = 2.0

    def __post_init__(self) -> None:
        for name in ("offboard_min_rate_hz", "com_of_loss_t"):
            if not getattr(self, name) > 0:
                raise ValueError(f"Px4Timing.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("com_of_engage_t", "com_fail_act_t", "com_disarm_land"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"Px4Timing.{name} [s] must be >= 0, got {getattr(self, name)!r}")


@dataclass
class Commander:
    """The mode and arming state machine with PX4's offboard rules (see module docstring).

    Attributes (read them, do not set them):
        mode: current :class:`Px4Mode`.
        armed: motors armed.
        failsafe: True while the offboard-loss failsafe is in charge (HOLD, then LAND).
        events: a list of ``(t, text)`` for what happened (mode changes, refusals, failsafe).
    """

    timing: Px4Timing = field(default_factory=Px4Timing)
    mode: Px4Mode = Px4Mode.POSCTL
    armed: bool = False
    failsafe: bool = False
    events: list = field(default_factory=list)
    _last_setpoint_t: float | None = None
    _stream_since_t: float | None = None
    _failsafe_since_t: float | None = None
    _landed_since_t: float | None = None
    _t: float = float("-inf")

    # -- the stream ------------------------------------------------------------------------
    def _check_time(self, t: float) -> None:
        if not t >= self._t:
            raise ValueError(f"Commander time must not go backwards: t = {t!r} s after "
                             f"{self._t!r} s")
        self._t = t

    def on_setpoint(self, t: float) -> None:
        """An offboard setpoint arrived at time ``t`` [s] (proof of life)."""
        self._check_time(t)
        gap = 1.0 / self.timing.offboard_min_rate_hz
        if self._last_setpoint_t is None or t - self._last_setpoint_t > gap:
            self._stream_since_t = t
        self._last_setpoint_t = t

    def stream_alive(self, t: float) -> bool:
        """Setpoints arriving at >= ``offboard_min_rate_hz`` up to time ``t``."""
        return (self._last_setpoint_t is not None
                and t - self._last_setpoint_t <= 1.0 / self.timing.offboard_min_rate_hz)

    def offboard_available(self, t: float) -> bool:
        """Alive, and for more than ``com_of_engage_t``: OFFBOARD may engage."""
        return (self.stream_alive(t) and self._stream_since_t is not None
                and t - self._stream_since_t > self.timing.com_of_engage_t)

    def setpoint_age(self, t: float) -> float:
        """Time since the last setpoint [s] (``inf`` if none ever came)."""
        return float("inf") if self._last_setpoint_t is None else t - self._last_setpoint_t

    # -- commands --------------------------------------------------------------------------
    def _log(self, t: float, text: str) -> None:
        self.events.append((t, text))

    def request_mode(self, t: float, mode: Px4Mode) -> CommandResult:
        """A mode change (``MAV_CMD_DO_SET_MODE``): PX4 refuses OFFBOARD without a stream."""
        self._check_time(t)
        if mode is Px4Mode.OFFBOARD and not self.offboard_available(t):
            self._log(t, "offboard refused: no setpoint stream at >= "
                         f"{self.timing.offboard_min_rate_hz:g} Hz for "
                         f"> {self.timing.com_of_engage_t:g} s")
            return CommandResult.TEMPORARILY_REJECTED
        if mode is not self.mode:
            self._log(t, f"mode {self.mode.name} -> {mode.name}")
        self.mode = mode
        self.failsafe = False
        self._failsafe_since_t = None
        return CommandResult.ACCEPTED

    def request_arm(self, t: float, arm: bool, landed: bool = True) -> CommandResult:
        """Arm or disarm (``MAV_CMD_COMPONENT_ARM_DISARM``).

        Arming in OFFBOARD needs an available stream; disarming in the air is refused (PX4
        refuses it unless forced; we have no force).
        """
        self._check_time(t)
        if arm:
            if self.mode is Px4Mode.OFFBOARD and not self.offboard_available(t):
                self._log(t, "arming refused: OFFBOARD without a setpoint stream")
                return CommandResult.TEMPORARILY_REJECTED
            if not self.armed:
                self._log(t, "armed")
            self.armed = True
            self._landed_since_t = None
            return CommandResult.ACCEPTED
        if self.armed and not landed:
            self._log(t, "disarm refused: not landed")
            return CommandResult.DENIED
        if self.armed:
            self._log(t, "disarmed")
        self.armed = False
        return CommandResult.ACCEPTED

    # -- the periodic check ----------------------------------------------------------------
    def update(self, t: float, landed: bool) -> None:
        """Run the failsafe and landing logic at time ``t`` (call it every control tick)."""
        self._check_time(t)
        tm = self.timing
        if (self.armed and self.mode is Px4Mode.OFFBOARD
                and self.setpoint_age(t) > tm.com_of_loss_t):
            self.failsafe = True
            self._failsafe_since_t = t
            self.mode = Px4Mode.HOLD
            self._log(t, f"failsafe: offboard setpoints lost for > {tm.com_of_loss_t:g} s, "
                         f"HOLD for {tm.com_fail_act_t:g} s, then LAND")
        if (self.failsafe and self.mode is Px4Mode.HOLD and self._failsafe_since_t is not None
                and t - self._failsafe_since_t >= tm.com_fail_act_t):
            self.mode = Px4Mode.LAND
            self._log(t, "failsafe: LAND")
        if self.armed and landed and self.mode is Px4Mode.LAND:
            if self._landed_since_t is None:
                self._landed_since_t = t
            elif t - self._landed_since_t >= tm.com_disarm_land:
                self.armed = False
                self._log(t, "landed: disarmed")
        else:
            self._landed_since_t = None
