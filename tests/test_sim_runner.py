"""Closed-loop runs, the command line and determinism (engineer B)."""
import json
from dataclasses import dataclass

import numpy as np
import pandas as pd
import pytest

from pinnvs.cli import main
from pinnvs.control.base import Command, Controller
from pinnvs.effects.base import Effect
from pinnvs.logs import load_log
from pinnvs.params import TABLE_I
from pinnvs.sim.cli import summarize
from pinnvs.sim.runner import fly


def test_cli_done_when_short(tmp_path, capsys):
    out = tmp_path / "run.parquet"
    rc = main(["simulate", "--trajectory", "lemniscate", "--radius", "1", "--speed", "0.5",
               "--altitude", "4", "--duration", "10", "--controller", "pid", "--camera",
               "projected", "--seed", "0", "--out", str(out), "--no-progress"])
    assert rc == 0
    log = load_log(out)
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["mass"] == TABLE_I.mass_kg and meta["marker_size"] == 0.5
    s = summarize(log)
    assert s["visible_fraction"] >= 0.95
    assert s["horizontal_rms_after_5s_m"] <= 0.5
    assert np.allclose(np.diff(log.t), 0.02)
    assert "wrote" in capsys.readouterr().out


def test_cli_bad_input(tmp_path, capsys):
    assert main(["simulate", "--duration", "1", "--out", str(tmp_path / "x.txt"),
                 "--no-progress"]) == 2
    assert main(["simulate", "--duration", "1", "--effects", "no_such_effect",
                 "--out", str(tmp_path / "x.parquet"), "--no-progress"]) == 2
    assert "no_such_effect" in capsys.readouterr().err


def test_same_seed_same_log_and_csv():
    a = fly(duration_s=2.0, seed=4, trajectory="circle")
    b = fly(duration_s=2.0, seed=4, trajectory="circle")
    pd.testing.assert_frame_equal(a.data, b.data, check_exact=True)
    assert a.meta == b.meta


class Hover(Controller):
    """Test controller commanding moments directly (the NMPC-style path)."""

    name = "hover"

    def update(self, obs):
        return Command(thrust_N=TABLE_I.hover_thrust_N, moments_body_Nm=np.zeros(3))


def test_plugin_controller_and_logged_commands():
    log = fly(duration_s=1.0, controller=Hover())
    assert np.allclose(log.thrust_N, TABLE_I.hover_thrust_N)
    assert np.allclose(log.moments_body, 0.0)
    assert np.allclose(log.p_world[-1], log.p_world[0], atol=1e-6)
    assert log.meta["controller"] == "hover"


@dataclass
class Spy(Effect):
    name = "test_spy"


def test_hidden_effects_and_landing():
    log = fly(duration_s=15.0, task="land", altitude_m=2.5, speed_mps=0.3,
              effects=[Spy()], record_effects=False)
    assert log.meta["effects"] == "hidden"
    assert log.meta["status"] == "landed"
    d = log.data
    last = d.iloc[-1]
    # resting on the marker plate (0.62 m square): feet 0.16 m under the centre of mass,
    # plate top at 0.30 m; within 0.25 m of the marker centre when the thrust is cut
    assert abs(last["z"] - 0.46) < 0.03
    assert np.hypot(last["x"] - last["tx"], last["y"] - last["ty"]) < 0.31
    touch = d.iloc[int(np.argmax(d["thrust"].to_numpy() == 0.0))]
    assert np.hypot(touch["x"] - touch["tx"], touch["y"] - touch["ty"]) < 0.25
    log2 = fly(duration_s=0.5, effects=[Spy()], record_effects=True)
    assert log2.meta["effects"] == ["test_spy()"]


def test_rendered_short_flight_tracks():
    log = fly(duration_s=2.0, camera="rendered", trajectory="cardioid", seed=2)
    assert log.data["visible"].mean() >= 0.95
    assert log.meta["camera"] == "rendered"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pid_tracks_under_the_real_preset(seed):
    """The data-collection flight of D's `real` half: motor lag, image latency, wind ..."""
    log = fly(duration_s=20.0, effects="real", seed=seed)
    s = summarize(log)
    assert s["visible_fraction"] >= 0.90, s
    assert s["horizontal_rms_after_5s_m"] <= 0.5, s


def test_pid_lands_under_the_real_preset():
    for seed in (0, 2):
        log = fly(duration_s=20.0, task="land", altitude_m=2.5, speed_mps=0.3,
                  effects="real", seed=seed)
        assert log.meta["status"] == "landed"
        d = log.data
        touch = d.iloc[int(np.argmax(d["thrust"].to_numpy() == 0.0))]
        # thrust cut over the 0.62 m plate
        assert np.hypot(touch["x"] - touch["tx"], touch["y"] - touch["ty"]) < 0.31


def test_camera_rate_and_frame_age():
    log = fly(duration_s=2.0, camera_hz=30.0, seed=0)
    u = log.data["u1"].to_numpy()
    new = np.count_nonzero(np.diff(u) != 0) + 1          # a new frame changes the pixels
    assert 55 <= new <= 61                                # 30 frames/s over 2 s
    assert log.meta["camera_hz"] == 30.0
    with pytest.raises(ValueError, match="camera_hz"):
        fly(duration_s=0.1, camera_hz=500.0)


def test_estimator_noise_option_in_a_flight():
    from pinnvs.sim.plant import EstimatorNoise

    a = fly(duration_s=3.0, estimator_noise=EstimatorNoise.typical(), seed=5)
    b = fly(duration_s=3.0, estimator_noise=EstimatorNoise.typical(), seed=5)
    c = fly(duration_s=3.0, seed=5)
    pd.testing.assert_frame_equal(a.data, b.data, check_exact=True)
    assert not np.allclose(a.data["vx"], c.data["vx"])
    assert summarize(a)["visible_fraction"] >= 0.95
