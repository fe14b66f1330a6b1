"""The image channels of diagnosis: the marker centre, the corners' pixel accelerations
(Eq. 6 with the camera's twist relative to the moving target), the camera effects fitted in
them, a false positive of a noise-free log, and an undetermined wind ``k_z``."""
import numpy as np
import pytest

from pinnvs.camera import project
from pinnvs.diagnose import diagnose
from pinnvs.diagnose.compare import residuals, rms
from pinnvs.diagnose.data import prepare
from pinnvs.experiments.excite import excitation_flight
from pinnvs.experiments.hidden import EXACT, hidden_flight
from pinnvs.diagnose.models import NominalModel
from pinnvs.effects.catalog import rotation_xyz
from pinnvs.effects.image_motion import (feature_accel_derivative, marker_centre_px,
                                         predict_feature_accel)
from pinnvs.effects.signals import Signals

SUBPIXEL = {"px": 0.05}         # a sub-pixel corner detector (typical estimator noise)
def test_marker_centre_is_the_image_of_the_centre_not_the_corner_mean():
    rng = np.random.default_rng(0)
    R = rotation_xyz(0.3, -0.2, 0.4)
    sq = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]) * 0.25
    centre = np.array([0.3, -0.2, 3.0]) + rng.normal(0, 0.1, 3)
    corners = project(centre + sq @ R.T, 250.0)[None]
    exact = project(centre, 250.0)
    assert np.allclose(marker_centre_px(corners)[0], exact, atol=1e-9)
    assert np.linalg.norm(corners[0].mean(axis=0) - exact) > 0.05      # perspective bias


@pytest.fixture(scope="module")
def exact_clean():
    return prepare(hidden_flight(10, names=[], noise=EXACT).log)


def test_nominal_corner_accelerations_match_a_noise_free_flight(exact_clean):
    ld = exact_clean
    meas = ld.meas["pixel_accel"]
    ok = np.all(np.isfinite(meas), axis=1)
    r = meas - predict_feature_accel(ld.sig)
    # the residual is the filter's own resolution: a few % of the signal, median < 0.5 px/s^2
    assert rms(r[ok]) < 0.05 * rms(meas[ok])
    assert np.median(np.abs(r[ok])) < 0.5
    # ignoring the AGV's turn (yaw rate 0) is a visible error in this channel
    s = ld.sig.subset(np.arange(len(ld)))
    s.root, s.root_index = None, None
    s.target_yaw_rate = np.zeros(len(s))
    assert rms((meas - predict_feature_accel(s))[ok]) > 1.5 * rms(r[ok])


def test_camera_regressors_are_derivatives_of_the_prediction(exact_clean):
    s = exact_clean.sig
    a = 0.01
    tilted = predict_feature_accel(s, R_body_cam=s.R_body_cam @ rotation_xyz(a, 0.0, 0.0))
    lin = predict_feature_accel(s) + a * feature_accel_derivative(s, axis=0)
    ok = np.all(np.isfinite(tilted), axis=1)
    full = tilted - predict_feature_accel(s)
    assert rms((tilted - lin)[ok]) < 0.05 * rms(full[ok])
    scaled = predict_feature_accel(s, f_px=s.f_px * 1.02)
    lin = predict_feature_accel(s) + 0.02 * feature_accel_derivative(s, focal_scale=True)
    assert rms((scaled - lin)[ok]) < 0.05 * rms((scaled - predict_feature_accel(s))[ok])


def _image_only(log):
    ld = prepare(log)
    del ld.meas["pixel"]          # only the corners' accelerations are compared
    return ld


def _true_camera_error(ld, eff, rows):
    R = ld.sig.R_body_cam @ rotation_xyz(getattr(eff, "roll_rad", 0.0),
                                         getattr(eff, "pitch_rad", 0.0), 0.0)
    f = ld.sig.f_px * getattr(eff, "scale", 1.0)
    r = ld.meas["pixel_accel"] - predict_feature_accel(ld.sig, f_px=f, R_body_cam=R)
    r = r[rows]
    return float(rms(r[np.all(np.isfinite(r), axis=1)]))


@pytest.mark.parametrize("name,seed", [("camera_focal", 9), ("camera_tilt", 10)])
def test_camera_effects_found_from_corner_accelerations_alone(name, seed):
    """On the flight that excites them (a hover above the ground vehicle's path, the marker
    sweeping the image), under closed-loop pose noise. On the tracking lemniscate, where the
    marker stays near the image centre, the focal scale is 'not significant' in this channel
    alone (the pose noise in the prediction swamps it)."""
    hf = hidden_flight(seed, names=[name], noise=SUBPIXEL, excite=True)
    ld = _image_only(hf.log)
    d = diagnose(ld)
    top = d.findings[0]
    assert top.name == name and top.significant, d.table()
    e = hf.effects[0]
    if name == "camera_focal":
        assert top.params["scale"] == pytest.approx(e.scale, abs=0.015)
    else:
        assert top.params["roll_rad"] == pytest.approx(e.roll_rad, abs=0.003)
        assert top.params["pitch_rad"] == pytest.approx(e.pitch_rad, abs=0.003)
    # held out: the error the effect causes in this channel (beyond what the model with the
    # true camera leaves: noise and the filter's resolution) falls by >= 50 %
    ref = _true_camera_error(ld, e, d.test_rows)
    before, after = d.error_before["pixel_accel"], d.error_after["pixel_accel"]
    assert np.sqrt(max(after ** 2 - ref ** 2, 0.0)) <= 0.5 * np.sqrt(before ** 2 - ref ** 2)
    # (the raw error cannot halve here: the corners' own noise through the Savitzky-Golay
    # second derivative, ~10 px/s^2, stays in it -- even against the exact states, where the
    # tilt's error falls 21.8 -> 12.8 px/s^2 and the focal scale's 11.1 -> 9.8)


def test_clean_flight_flags_nothing_in_the_image_channel():
    ld = _image_only(hidden_flight(0, names=[], noise=SUBPIXEL).log)
    d = diagnose(ld)
    assert not d.significant, d.table()
    ld = _image_only(hidden_flight(0, names=[], noise={**EXACT, **SUBPIXEL}).log)
    w = residuals(ld, NominalModel(), whiten=True)["pixel_accel"]
    # at the noise floor (median |whitened| 0.67 for pure noise; manoeuvres with a large jerk
    # add the filter's resolution, a few px/s^2, on a few samples)
    assert np.nanmedian(np.abs(w)) < 1.0


class _DragModel:
    """A user's model: the nominal one plus a fitted horizontal drag (book chapter 11)."""

    name = "nominal + my drag"

    def __init__(self, ld):
        self.nominal = NominalModel()
        r = residuals(ld, self.nominal)["accel_world"]
        x = ld.smooth(self.drag_direction(ld.sig))
        self.k = float(np.sum(x * r) / np.sum(x * x))

    @staticmethod
    def drag_direction(sig: Signals):
        v_body = sig.world_to_body(sig.v_world) * np.array([1.0, 1.0, 0.0])
        return -sig.body_to_world(v_body) / sig.mass_kg

    def predict(self, sig):
        out = self.nominal.predict(sig)
        out["accel_world"] = out["accel_world"] + self.k * self.drag_direction(sig)
        return out


def test_noise_free_log_with_a_user_base_model_flags_no_camera_effect():
    """Regression: the marker centre was taken as the mean of the four corners, which is not
    the image of the centre under perspective (0.07 px RMS here); a noise-free log resolves
    that, and camera_focal came out 'significant' at scale 1.0017."""
    from pinnvs.sim.runner import fly
    log = fly(trajectory="circle", radius_m=2.0, speed_mps=1.0, altitude_m=4.0,
              duration_s=20.0, effects=["linear_drag:k_xy=0.4,k_z=0"], seed=0,
              record_effects=False)
    ld = prepare(log)
    assert rms(residuals(ld, NominalModel())["pixel"]) < 1e-6
    d = diagnose(ld, base=_DragModel(ld))
    sig = {f.name for f in d.significant}
    assert not sig & {"camera_focal", "camera_tilt"}, d.table()


def test_wind_kz_in_level_flight_is_undetermined_not_a_number():
    hf = hidden_flight(11, names=["wind"])
    d = diagnose(hf.log)
    w = d.finding("wind")
    assert w.significant
    assert "k_z" in w.undetermined and "k_z" not in w.params and "vz" not in w.params
    js = d.to_json()["effects"][0]
    assert js["name"] == "wind" and "k_z" in js["undetermined"]


def test_wind_drag_k_xy_recovered_and_told_apart_on_the_speed_sweep():
    """The drag inside the wind (F = -k_xy (v - w)): on the lemniscate (constant 0.5 m/s)
    k_xy and the wind speed are recovered within 5 %, but linear and quadratic drag cannot be
    told apart at constant speed (reported 'ambiguous', naming the flight that tells); on the
    speed sweep the drag is linear drag, unambiguously."""
    hf = hidden_flight(11, names=["wind"])
    d = diagnose(hf.log)
    w, e = d.finding("wind"), hf.effects[0]
    assert w.significant and w.params["k_xy"] == pytest.approx(e.k_xy, rel=0.05), d.table()
    lin = d.finding("linear_drag")
    assert lin.status == "ambiguous" and "quadratic_drag" in lin.ambiguous_with, d.table()
    for seed in (11, 13):
        hf = hidden_flight(seed, names=["wind"], **excitation_flight("drag", 20, seed))
        d = diagnose(hf.log)
        w, e = d.finding("wind"), hf.effects[0]
        assert w.significant and d.finding("linear_drag").status == "significant", d.table()
        assert w.params["k_xy"] == pytest.approx(e.k_xy, rel=0.05)
        assert np.hypot(w.params["vx"] - e.vx, w.params["vy"] - e.vy) \
            < 0.05 * np.hypot(e.vx, e.vy)
