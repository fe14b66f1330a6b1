"""The plant, the mixer and the AGV paths (engineer B)."""
from dataclasses import dataclass, field

import numpy as np
import pytest

from pinnvs.effects.base import Effect
from pinnvs.params import TABLE_I
from pinnvs.sim.mixer import ROTOR_POSITIONS_BODY_M, ROTOR_YAW_SIGN, allocation_matrix, mix, unmix
from pinnvs.sim.plant import Plant
from pinnvs.sim.trajectories import TRAJECTORIES, make_trajectory


@dataclass
class ConstantForce(Effect):
    """Test-local effect: a constant world-frame force [N] and body torque [N m]."""

    name = "test_constant_force"
    force_world: np.ndarray = field(default_factory=lambda: np.array([0.6, -0.3, 0.0]))
    torque_body: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def wrench(self, s, rng):
        return np.asarray(self.force_world, float), np.asarray(self.torque_body, float)


@dataclass
class HalfThrust(Effect):
    """Test-local actuator effect: every rotor gives half its command."""

    name = "test_half_thrust"

    def actuate(self, cmd, prev, dt, s):
        return 0.5 * np.asarray(cmd)


def test_mixer_geometry_and_round_trip():
    a = TABLE_I.arm_length_m / np.sqrt(2)
    assert np.allclose(ROTOR_POSITIONS_BODY_M[0], [a, -a, 0])      # 1 front-right
    assert np.allclose(ROTOR_POSITIONS_BODY_M[2], [a, a, 0])       # 3 front-left
    assert list(ROTOR_YAW_SIGN) == [-1, -1, 1, 1]
    rng = np.random.default_rng(0)
    for _ in range(20):
        T, M = rng.uniform(5, 25), rng.normal(0, 0.3, 3)
        T2, M2 = unmix(mix(T, M))
        assert np.isclose(T2, T) and np.allclose(M2, M)
    # a positive roll moment (about +x, FLU) needs more thrust on the left rotors (y > 0)
    f = mix(14.7, [0.2, 0, 0])
    assert f[1] + f[2] > f[0] + f[3]
    # the allocation matrix is r x F summed with the yaw reaction
    A = allocation_matrix()
    fi = rng.uniform(0, 5, 4)
    torque = sum(np.cross(r, [0, 0, fk]) for r, fk in zip(ROTOR_POSITIONS_BODY_M, fi))
    assert np.allclose(A[1:3] @ fi, torque[:2])


def test_hover_holds_and_free_fall():
    p = Plant()
    p.reset(p_world=(0, 0, 4))
    for _ in range(250):
        p.step(TABLE_I.hover_thrust_N, np.zeros(3), 0.004)
    m = p.measure()
    assert abs(m.t - 1.0) < 1e-9
    assert np.allclose(m.p_world, [0, 0, 4], atol=1e-6)
    p.reset(p_world=(0, 0, 10))
    p.step(0.0, np.zeros(3), 0.5)
    assert np.isclose(p.measure().v_world[2], -TABLE_I.g_mps2 * 0.5, rtol=1e-6)


def test_wrench_effect_gives_F_over_m():
    fx = ConstantForce()
    p = Plant(effects=[fx])
    p.reset(p_world=(0, 0, 4))
    T = 0.8
    for _ in range(int(T / 0.004)):
        p.step(TABLE_I.hover_thrust_N, np.zeros(3), 0.004)
    a = p.measure().v_world / T
    assert np.allclose(a, fx.force_world / TABLE_I.mass_kg, atol=1e-6)


def test_torque_effect_gives_angular_acceleration():
    fx = ConstantForce(force_world=np.zeros(3), torque_body=np.array([0.0, 0.0, 0.003]))
    p = Plant(effects=[fx])
    T = 0.2
    for _ in range(int(T / 0.004)):
        p.step(TABLE_I.hover_thrust_N, np.zeros(3), 0.004)
    assert np.isclose(p.measure().w_body[2], 0.003 / TABLE_I.Jz_kgm2 * T, rtol=1e-3)


def test_actuate_effect_and_yaw_moment():
    p = Plant(effects=[HalfThrust()])
    p.reset(p_world=(0, 0, 10))
    p.step(TABLE_I.hover_thrust_N, np.zeros(3), 0.2)
    # half the hover thrust: a = g/2 downwards
    assert np.isclose(p.measure().v_world[2], -0.5 * TABLE_I.g_mps2 * 0.2, rtol=1e-6)
    # a yaw moment through the rotors' reaction torque: w_z = M_z / J_z t
    p = Plant()
    p.step(TABLE_I.hover_thrust_N, [0, 0, 0.01], 0.1)
    assert np.isclose(p.measure().w_body[2], 0.01 / TABLE_I.Jz_kgm2 * 0.1, rtol=1e-3)


def test_rotor_clipping():
    p = Plant()
    p.reset(p_world=(0, 0, 10))
    p.step(1000.0, np.zeros(3), 0.1)   # asks for far more than 4 x 8 N
    a = p.measure().v_world[2] / 0.1
    assert np.isclose(a, 4 * TABLE_I.max_rotor_thrust_N / TABLE_I.mass_kg - TABLE_I.g_mps2,
                      rtol=1e-6)


def test_range_sensor_and_bad_input():
    p = Plant(agv_trajectory=make_trajectory("circle", radius_m=1.0))
    p.reset(p_world=(5, 5, 3))
    # the sensor sits 6 cm under the centre of mass, looking down at the ground
    assert np.isclose(p.measure().range_m, 3 - 0.06, atol=1e-6)
    x, y = p.agv_trajectory.position(0)
    p.reset(p_world=(x, y, 3))
    assert np.isclose(p.measure().range_m, 3 - 0.06 - 0.30, atol=1e-6)  # AGV top at 0.30 m
    with pytest.raises(ValueError, match="physics steps"):
        p.step(10.0, np.zeros(3), 0.0005)
    with pytest.raises(ValueError, match="non-finite"):
        p.step(float("nan"), np.zeros(3), 0.004)
    with pytest.raises(ValueError, match="500"):
        Plant(physics_hz=100)


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_paths_have_constant_speed(name):
    path = make_trajectory(name, radius_m=1.5, speed_mps=0.7)
    t = np.arange(0.0, 15.0, 0.005)
    P = path.sample(t)
    v_fd = np.diff(P, axis=0) / 0.005
    assert np.allclose(np.linalg.norm(v_fd, axis=1), 0.7, atol=2e-3)
    v = np.array([path.velocity(ti + 0.0025) for ti in t[:-1]])
    assert np.median(np.linalg.norm(v - v_fd, axis=1)) < 1e-3
    with pytest.raises(ValueError, match="radius_m"):
        make_trajectory(name, radius_m=-1)


def test_actuator_chain_keeps_each_effects_own_state():
    """Motor lag then thrust scale: the lag's state is its own output, so the rotors settle
    at scale x command (the first round fed the scaled thrust back into the lag: 2.4x)."""
    from pinnvs.effects.catalog import MotorLag, ThrustScale

    p = Plant(effects=[MotorLag(tau_s=0.047), ThrustScale(scale=1.0127)])
    T = 1.1 * TABLE_I.hover_thrust_N
    p.step(T, np.zeros(3), 0.5)              # 10 time constants
    assert np.allclose(p.rotor_thrust_N, 1.0127 * T / 4, rtol=1e-4)
    # and the lag itself: after one time constant from hover, 1 - 1/e of the step
    p.reset()
    T0 = TABLE_I.hover_thrust_N
    p.step(T0 + 2.0, np.zeros(3), 0.048)
    lagged = (np.asarray(p.rotor_thrust_N) / 1.0127 - T0 / 4) / (2.0 / 4)
    assert np.allclose(lagged, 1 - np.exp(-0.048 / 0.047), atol=1e-9)


def test_effect_wrench_is_held_for_the_inner_period():
    @dataclass
    class TimeForce(Effect):
        """A force that depends on time: sampled at the start of each 4 ms hold."""

        name = "test_time_force"
        samples: list = field(default_factory=list)

        def wrench(self, s, rng):
            self.samples.append(s.t)
            return np.array([0.0, 0.0, 0.0]), np.zeros(3)

    e = TimeForce()
    p = Plant(effects=[e])
    p.step(TABLE_I.hover_thrust_N, np.zeros(3), 0.02)
    assert np.allclose(e.samples, np.arange(5) * 0.004)
    assert p.hold_steps == round(p.physics_hz * 0.004)


def test_physics_500_hz_matches_1_khz():
    from pinnvs.sim.runner import fly

    a = fly(duration_s=5.0, physics_hz=1000.0)
    b = fly(duration_s=5.0, physics_hz=500.0)
    assert np.abs(a.p_world - b.p_world).max() < 2e-3      # [m]
    assert b.meta["physics_hz"] == 500.0


def test_estimator_noise_is_seeded_and_has_its_magnitude():
    from pinnvs.sim.plant import EstimatorNoise

    en = EstimatorNoise(sigma_p_m=0.05, sigma_v_mps=0.1, sigma_att_rad=0.01, sigma_range_m=0.02)
    p, q = Plant(estimator_noise=en, seed=3), Plant(estimator_noise=en, seed=3)
    P = np.array([p.measure().p_world for _ in range(4000)])
    assert np.allclose(P.std(axis=0), 0.05, rtol=0.06)
    assert np.allclose(P.mean(axis=0), [0, 0, 4.0], atol=0.005)
    m1 = p.measure()
    ang = [2 * np.arccos(min(1.0, abs(p.measure().q_wb[0]))) for _ in range(2000)]
    # the angle of a 3-D Gaussian rotation: Maxwell, mean 2 sigma sqrt(2 / pi)
    assert abs(np.mean(ang) - 2 * 0.01 * np.sqrt(2 / np.pi)) < 0.001
    assert np.isclose(np.linalg.norm(m1.q_wb), 1.0)
    r = Plant(estimator_noise=en, seed=3)
    assert np.array_equal(r.measure().p_world, Plant(estimator_noise=en, seed=3).measure().p_world)
    clean = Plant().measure()
    assert np.array_equal(clean.p_world, [0, 0, 4.0])
    with pytest.raises(ValueError, match="sigma_p_m"):
        EstimatorNoise(sigma_p_m=-1.0)


def _lowest_point_m(p: Plant) -> float:
    """Lowest world z of the quadrotor's colliding geoms [m] (their bounding boxes, via
    MuJoCo's per-geom AABB in the geom frame)."""
    import mujoco

    m, d = p.model, p.data
    quad = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "quad")
    low = np.inf
    for g in np.flatnonzero((m.geom_bodyid == quad) & (m.geom_contype > 0)):
        c, h = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
        R = d.geom_xmat[g].reshape(3, 3)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        low = min(low, float((d.geom_xpos[g] + (c + corners * h) @ R.T)[:, 2].min()))
    return low


@pytest.mark.parametrize("xy, q_wb", [
    ((3.0, 0.0), (0.0, 1.0, 0.0, 0.0)),                         # upside down, clear of the AGV
    ((0.35, 0.05), (np.cos(1.2), np.sin(1.2), 0.0, 0.0)),       # tipped 137 deg, on the AGV's edge
])
def test_a_tipped_vehicle_rests_on_its_airframe_above_the_ground(xy, q_wb):
    import mujoco

    p = Plant()                                  # the AGV parked at the origin
    p.reset(p_world=(*xy, 1.0))
    p.data.qpos[3:7] = q_wb
    mujoco.mj_forward(p.model, p.data)
    p.step(0.0, np.zeros(3), 2.5)                # rotors off: a drop from 1 m
    d = p.data
    assert d.ncon >= 1                           # it rests on something
    assert float(d.qpos[2]) > 0.02               # the centre of mass is above the ground
    # no part sinks: contacts penetrate by millimetres at most (soft contacts)
    assert min(d.contact[i].dist for i in range(d.ncon)) > -6e-3
    assert _lowest_point_m(p) > -0.01
    assert np.linalg.norm(d.qvel[0:3]) < 0.05    # at rest


def test_airframe_reach_is_inside_the_contact_ceiling():
    """Contacts are skipped while the feet are ``contact_margin_m`` above the AGV: that is
    safe only if no colliding part reaches further than that below the centre of mass."""
    import mujoco

    p = Plant()
    m = p.model
    quad = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "quad")
    geoms = np.flatnonzero((m.geom_bodyid == quad) & (m.geom_contype > 0))
    assert len(geoms) > 4                        # more than the four feet collide
    reach = max(np.linalg.norm(m.geom_pos[g]) + m.geom_rbound[g] for g in geoms)
    assert reach < p.geometry.leg_drop_m + p.contact_margin_m


def test_height_for_ground_effect_is_over_the_surface_beneath():
    """Over the AGV's deck the effects see the deck, not the floor (ground effect at landing)."""
    import mujoco

    from pinnvs.effects import make_effect
    from pinnvs.sim.plant import Plant
    from pinnvs.sim.trajectories import make_trajectory

    plant = Plant(agv_trajectory=make_trajectory("circle", radius_m=1.0, speed_mps=1e-4),
                  effects=[make_effect("ground_effect")])
    top = plant.geometry.agv_top_m
    gains = {}
    for where, xy in (("deck", (1.0, 0.0)), ("floor", (3.0, 0.0))):
        plant.reset(p_world=(*xy, 0.8))
        mujoco.mj_forward(plant.model, plant.data)
        s = plant.truth()
        gains[where] = s.height_agl_m
    assert abs(gains["deck"] - (0.8 - top)) < 1e-6
    assert abs(gains["floor"] - 0.8) < 1e-6
    plant.close()
