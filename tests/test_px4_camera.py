"""The camera on the PX4 path: frames are made in the world from the truth (true camera, its
effects) and reach the companion over their own channel with the AGV's odometry; the
companion gets no trajectory and no truth."""
from __future__ import annotations

import inspect
import math
import socket

import numpy as np
import pytest

from pinnvs.control.pid import ImagePID
from pinnvs.frames import R_BODY_CAM_NOMINAL, quat_to_rotmat
from pinnvs.logs import IMAGE_COLUMNS
from pinnvs.params import TABLE_I
from pinnvs.px4 import companion
from pinnvs.px4.autopilot import make_autopilot
from pinnvs.px4.camera_link import (AgvOdometry, CameraLinkError, InProcessCameraLink,
                                    UdpCameraLink, UdpCameraServer, decode_message,
                                    encode_frame, encode_odometry, encode_subscribe)
from pinnvs.px4.companion import fly_offboard
from pinnvs.px4.inprocess import InProcessFlight
from pinnvs.sim.scene import GEOMETRY, marker_corners_marker_m
from pinnvs.sim.trajectories import make_trajectory
from pinnvs.sim.vision import CameraFrame, ProjectedCamera, project_points_px

HOVER = TABLE_I.hover_thrust_N
CORNERS_M = marker_corners_marker_m(TABLE_I.camera.marker_size_m)


def nominal_from(p_world, q_wb, marker_c, heading) -> np.ndarray:
    """What a companion that knew the target would compute: the nominal pinhole projection of
    the marker from a pose, (4, 2) [px]."""
    cy, sy = math.cos(heading), math.sin(heading)
    P = marker_c + CORNERS_M @ np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]]).T
    R_wb = quat_to_rotmat(q_wb)
    return project_points_px(P, R_wb @ R_BODY_CAM_NOMINAL,
                             p_world + R_wb @ np.asarray(GEOMETRY.t_body_cam_m),
                             TABLE_I.camera.f_px)[0]


def stream_for(fc, seconds, **sp):
    tel = fc.telemetry()
    for _ in range(int(round(seconds / 0.02))):
        fc.send_attitude_target(**sp)
        tel = fc.wait(0.02)
    return tel


def test_the_companion_is_given_no_trajectory():
    params = inspect.signature(fly_offboard).parameters
    assert "trajectory" not in params and "camera" in params
    assert not hasattr(companion, "TelemetryCamera")
    # what crosses to the companion: frames and odometry, nothing else
    public = {n for n in dir(InProcessCameraLink) if not n.startswith("_")}
    assert public == {"frame", "odometry", "close", "description"}


def test_frames_are_the_worlds_truth_not_the_telemetry_pose():
    with InProcessFlight(start_altitude_m=3.0, trajectory="cardioid",
                         estimator_noise="typical", seed=3) as fc:
        fc.connect()
        link = fc.camera_link()
        stream_for(fc, 1.1, thrust_N=HOVER, q_wb=fc.telemetry().q_wb)
        fc.start_offboard()
        truth_cam = ProjectedCamera(fc.ap.plant)     # the test's oracle, on the plant
        gaps, n_seen = [], 0
        for k in range(6):
            tel = stream_for(fc, 0.2, thrust_N=HOVER, euler_rad=[0.03 * k, -0.02 * k, 0.2])
            frame, odo = link.frame(tel.t), link.odometry(tel.t)
            assert frame.t == pytest.approx(tel.t) and odo.t == pytest.approx(tel.t)
            truth = truth_cam.observe()
            assert frame.visible == truth.visible
            if not frame.visible:
                continue
            n_seen += 1
            np.testing.assert_allclose(frame.uv_px, truth.uv_px, atol=1e-9)   # world's truth
            # ... which the telemetry pose (with its estimator error) does not reproduce
            gaps.append(frame.uv_px - nominal_from(tel.p_world, tel.q_wb, odo.p_world,
                                                   odo.heading_rad))
            assert np.linalg.norm(tel.p_world - fc.ap.plant.truth().p_world) > 1e-4
        assert n_seen >= 4
        rms = float(np.sqrt(np.mean(np.square(gaps))))
        print(f"pixel gap to the telemetry pose: {rms:.2f} px")
        assert 0.3 < rms < 10.0, rms      # ~ f (2 cm / 3 m + 0.005 rad) ~ 1-2 px


def test_camera_focal_in_the_world_scales_the_companions_pixels():
    path = make_trajectory("circle", radius_m=1.0, speed_mps=0.5)
    with InProcessFlight(start_altitude_m=4.0, trajectory="circle",
                         effects=["camera_focal:scale=1.1"]) as fc:
        log = fly_offboard(fc, ImagePID(altitude_m=4.0), 3.0)
    d = log.data
    assert log.meta["f"] == pytest.approx(TABLE_I.camera.f_px)     # the nominal is told
    uv = d[list(IMAGE_COLUMNS)].to_numpy().reshape(-1, 4, 2)
    ref = np.array([nominal_from(np.array(p), np.array(q), np.array([*path.position(t),
                                                                     GEOMETRY.agv_top_m]),
                                 path.heading(t))
                    for t, p, q in zip(d["t"], log.p_world, log.q_wb)])
    vis = d["visible"].to_numpy() == 1
    assert vis.mean() > 0.9
    a, b = uv[vis].ravel(), ref[vis].ravel()
    scale = float(a @ b / (b @ b))
    assert scale == pytest.approx(1.1, abs=1e-6)
    assert np.abs(a - 1.1 * b).max() < 1e-6


def test_rendered_world_camera_through_the_same_link():
    with InProcessFlight(start_altitude_m=3.0, camera="rendered") as fc:
        fc.connect()
        link = fc.camera_link()
        tel = fc.wait(0.2)
        frame = link.frame(tel.t)
        assert "rendered (30 Hz" in link.description
        assert frame.visible and tel.t - 1 / 30 - 1e-6 <= frame.t <= tel.t
        ref = nominal_from(tel.p_world, tel.q_wb, np.array([0.0, 0.0, GEOMETRY.agv_top_m]), 0.0)
        assert np.abs(frame.uv_px - ref).max() < 1.5       # ArUco corners vs the pinhole


def test_wire_format_round_trip_and_refusals():
    f = CameraFrame(1.25, np.arange(8.0).reshape(4, 2) - 3.5, True)
    kind, (g, t_next) = decode_message(encode_frame(f, 1.27, seq=5))
    assert kind == 1 and g.t == 1.25 and t_next == 1.27 and g.visible
    np.testing.assert_array_equal(g.uv_px, f.uv_px)
    kind, g = decode_message(encode_frame(CameraFrame(2.0, np.full((4, 2), np.nan), False), 2.02))
    assert not g[0].visible and np.isnan(g[0].uv_px).all()
    o = AgvOdometry(0.5, np.array([1.0, 2.0, 0.3]), np.array([0.1, -0.2]), 0.7)
    kind, p = decode_message(encode_odometry(o))
    assert kind == 2 and p.heading_rad == 0.7
    np.testing.assert_array_equal(p.p_world, o.p_world)
    assert decode_message(encode_subscribe()) == (3, None)
    good = encode_frame(f, 1.27)
    for bad, what in [(good[:-1], "bytes"), (b"XXXX" + good[4:], "magic"), (b"", "shorter"),
                      (good[:5] + bytes([9]) + good[6:], "kind"),
                      (encode_frame(CameraFrame(math.nan, f.uv_px, True), 1.0), "not finite")]:
        with pytest.raises(CameraLinkError, match=what):
            decode_message(bad)


def test_udp_camera_channel_on_loopback_drops_junk():
    ap = make_autopilot(start_altitude_m=2.0)
    server = UdpCameraServer(ap.world_camera, port=0)
    link = UdpCameraLink(server.port, wait_s=0.0)
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert server.sock.getsockname()[0] == "127.0.0.1"
        junk.sendto(b"\x00not a frame", ("127.0.0.1", server.port))
        for _ in range(100):                  # the SUBSCRIBE and the junk arrive
            server.drain()
            if server.peer is not None and server.bad_datagrams:
                break
            link._pump(0.01)
        assert server.peer is not None and server.bad_datagrams == 1
        server.sock.sendto(b"PNVC\x01\x01junk", link.sock.getsockname())   # from the world
        junk.sendto(encode_subscribe(), link.sock.getsockname())            # not from it
        ap.run_for(0.1)                       # 5 frames and 5 odometry readings go out
        frame = None
        for _ in range(100):
            link._pump(0.01)
            if link.frames_in >= 5:
                frame = link.frame(ap.t)
                break
        assert frame is not None and link.bad_datagrams == 1
        assert frame.t == pytest.approx(ap.t) and frame.visible
        np.testing.assert_array_equal(frame.uv_px, ap.world_camera.frame.uv_px)
        assert link.odometry(ap.t).t == pytest.approx(ap.t)
    finally:
        junk.close()
        link.close()
        server.close()
        ap.plant.close()
