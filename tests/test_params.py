"""Table I and the assumptions made to use it."""
import math

import pytest

from pinnvs.params import CAMERA, NMPC, TABLE_I, TABLE_I_PRINTED_JY, CameraParams


def test_table_i_values_as_printed_except_jy():
    assert TABLE_I.mass_kg == 1.5
    assert TABLE_I.g_mps2 == 9.8
    assert TABLE_I.Jx_kgm2 == 0.0150
    assert TABLE_I.Jz_kgm2 == 0.0300
    assert CAMERA.focal_equiv_mm == 27.0


def test_printed_jy_violates_rigid_body_triangle_inequality_and_ours_does_not():
    jx, jz = TABLE_I.Jx_kgm2, TABLE_I.Jz_kgm2
    assert jx + TABLE_I_PRINTED_JY < jz            # no rigid body has these moments
    jx, jy, jz = TABLE_I.inertia_kgm2
    for a, b, c in ((jx, jy, jz), (jy, jz, jx), (jz, jx, jy)):
        assert a + b >= c - 1e-12


def test_focal_length_35mm_equivalent_matches_brio_fov():
    # 27 mm equivalent -> 77.4 deg diagonal, the BRIO 500's 78 deg setting.
    assert CAMERA.fov_diagonal_deg() == pytest.approx(77.4, abs=0.1)
    # In pixels: proportional to the image diagonal.
    assert CAMERA.focal_px(640, 480) == pytest.approx(2 * CAMERA.focal_px(320, 240))
    # Back to the field of view: atan(half diagonal / f_px) is the same at any resolution.
    for w, h in ((320, 240), (1920, 1080), (3840, 2160)):
        fov = 2 * math.degrees(math.atan(math.hypot(w, h) / 2 / CAMERA.focal_px(w, h)))
        assert fov == pytest.approx(CAMERA.fov_diagonal_deg())


def test_vertical_fov_consistent_with_focal_px():
    cam = CameraParams()
    assert math.tan(math.radians(cam.fov_vertical_deg()) / 2) * cam.f_px == pytest.approx(
        cam.height_px / 2)


def test_state_size_is_4n_plus_8():
    assert NMPC.n_states == 24 and NMPC.n_points == 4


def test_params_are_frozen_and_copyable():
    with pytest.raises(Exception):
        TABLE_I.mass_kg = 2.0  # type: ignore[misc]
    heavier = TABLE_I.with_(mass_kg=1.8)
    assert heavier.mass_kg == 1.8 and TABLE_I.mass_kg == 1.5
    assert heavier.hover_thrust_N == pytest.approx(1.8 * 9.8)
