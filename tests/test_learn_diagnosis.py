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
