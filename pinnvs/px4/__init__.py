"""The PX4 interface: what a companion computer calls, and a small PX4-like far end.

* :mod:`pinnvs.px4.interface` -- :class:`~pinnvs.px4.interface.FlightInterface` (connect, arm,
  disarm, start/stop offboard, land, attitude + thrust and body-rate + thrust setpoints,
  telemetry, wait, close) and :class:`~pinnvs.px4.interface.Telemetry`, in ENU/FLU, SI units;
* :mod:`pinnvs.px4.inprocess` -- the backend that drives the simulator in this process;
* :mod:`pinnvs.px4.mavlink_backend` -- the backend speaking MAVLink 2 over UDP on 127.0.0.1;
* :mod:`pinnvs.px4.autopilot` -- the far end: PX4's offboard rules, failsafe, inner loops,
  over the simulator; ``python -m pinnvs autopilot`` runs it as a MAVLink process;
* :mod:`pinnvs.px4.commander` -- PX4's offboard rules as a pure state machine;
* :mod:`pinnvs.px4.conventions` -- PX4's modes, NED/FRD setpoints, normalised thrust/torque
  (the frame conversions themselves are :mod:`pinnvs.frames`);
* :mod:`pinnvs.px4.position` -- the position cascade PX4 flies its HOLD and LAND modes with;
* :mod:`pinnvs.px4.companion` -- fly a ``pinnvs`` controller in offboard and log the flight.
* :mod:`pinnvs.px4.camera_link` -- the world's camera and the AGV's odometry, made on the
  simulator side from the truth and sent to the companion on their own channel (UDP on
  127.0.0.1 or in-process), never through the autopilot.

Submodules are imported on use (the simulator needs ``MUJOCO_GL`` before MuJoCo loads).
"""
