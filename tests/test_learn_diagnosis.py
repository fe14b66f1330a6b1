"""The diagnosis adapter: an ADVS flow map read back as accelerations on a flown log."""
from __future__ import annotations

import numpy as np
import pytest

from pinnvs.diagnose.data import prepare
from pinnvs.diagnose.models import Model, NominalModel
from pinnvs.learn.base import NominalADVSModel
from pinnvs.learn.diagnosis import DiagnosisAdapter
from pinnvs.sim.runner import fly


@pytest.fixture(scope="module")
def sig():
    log = fly("lemniscate", duration_s=3.0, camera="projected", seed=0)
    return prepare(log).sig


def test_nominal_flow_map_through_the_adapter_is_the_nominal_rigid_body(sig):
    """The nominal ADVS model, stepped over each interval and read back through Eq. 10's image
    relation, gives the accelerations of the nominal rigid body (Eq. 4) on the same log."""
    adapter = DiagnosisAdapter(NominalADVSModel())
    assert isinstance(adapter, Model)
    got, ref = adapter.predict(sig), NominalModel().predict(sig)
    assert adapter.image_rows.mean() > 0.8
    ok = adapter.image_rows
    a_err = np.abs(got["accel_world"][ok] - ref["accel_world"][ok])
    assert np.percentile(a_err, 95) < 0.05 * max(1.0, np.abs(ref["accel_world"]).max()), a_err.max()
    w_err = np.abs(got["alpha_body"] - ref["alpha_body"])
    assert np.percentile(w_err, 95) < 0.05 * max(1.0, np.abs(ref["alpha_body"]).max()), w_err.max()


def test_the_adapter_gives_a_flow_map_model_pixel_channels(sig):
    """A flow-map model's image channels reach the diagnosis: the marker centre one step
    ahead [px] and the corner accelerations [px/s^2]. Judged against the measured pixels and
    against the diagnosis's own nominal corner accelerations (Eq. 6, a second
    implementation): the nominal ADVS model's one-step centre is far closer to the measured
    one than holding the last pixel is, and its corner accelerations follow Eq. 6's
    (correlation > 0.6, measured 0.76: the paper's restricted model, Eq. 10, leaves out the
    rotational terms of the camera's twist that Eq. 6 keeps; no pixel acceleration, or one of
    the wrong sign, scores <= 0)."""
    adapter = DiagnosisAdapter(NominalADVSModel())
    got, ref = adapter.predict(sig), NominalModel().predict(sig)
    assert {"pixel", "pixel_accel"} <= set(got)
    assert got["pixel_accel"].shape == ref["pixel_accel"].shape == (len(sig), 8)
    meas = sig.uv_meas_px
    ok = np.isfinite(got["pixel"]).all(axis=1) & np.isfinite(meas).all(axis=1)
    ok[0] = False
    assert ok.mean() > 0.8
    err_model = np.sqrt(np.mean((got["pixel"][ok] - meas[ok]) ** 2))
    prev = np.roll(meas, 1, axis=0)
    err_hold = np.sqrt(np.mean((prev[ok] - meas[ok]) ** 2))
    assert err_model < 0.5 * err_hold, (err_model, err_hold)
    both = np.isfinite(got["pixel_accel"]).all(axis=1) & np.isfinite(ref["pixel_accel"]).all(axis=1)
    a, b = got["pixel_accel"][both].ravel(), ref["pixel_accel"][both].ravel()
    assert both.mean() > 0.8 and np.corrcoef(a, b)[0, 1] > 0.6
    assert not np.isfinite(got["pixel"][~adapter.image_rows]).any()
