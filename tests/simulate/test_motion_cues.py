"""The hand motion and the direction cues of the simulator (issue 13): tremor band and amplitude,
wobble, the drag tilt's sign following the direction of travel, anatomy that changes along the arm,
and the earlier regime (config/ablations/hard_synthetic.yaml) left exactly as it was."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from ultrasodm.core import geometry
from ultrasodm.simulate import Protocol, SimConfig, make_phantom, scaled_S, simulate_sweep
from ultrasodm.simulate.config import FRAME_RATE_HZ
from ultrasodm.simulate.probe import fan_geometry
from ultrasodm.simulate.trajectory import band_noise, drag_tilt, lean_angle

SIZE = (48, 64)
QUIET = {"events": {"rapid_motion": 0, "poor_contact": 0, "gain": 0, "slip": 0}, "reversals_per_100_frames": 0.0}
HARD = yaml.safe_load((Path(__file__).parents[2] / "config" / "ablations" / "hard_synthetic.yaml").read_text())[
    "simulate"
]


def _local_params(sweep):
    return geometry.matrix_to_params(np.linalg.inv(sweep.poses[:-1]) @ sweep.poses[1:])


def test_tremor_is_band_limited_and_aliases_above_nyquist():
    # A 9-10 Hz band sampled at 20 Hz stays at 9-10 Hz; an 11-12 Hz band aliases to 8-9 Hz (20 - f).
    # Without the oversampling an FFT mask at 20 Hz would return nothing above 10 Hz at all.
    rng = np.random.default_rng(0)
    for band, expect in (((9.0, 10.0), (9.0, 10.0)), ((11.0, 12.0), (8.0, 9.0))):
        x = band_noise(rng, 4000, 1, band)[:, 0]
        np.testing.assert_allclose(x.std(), 0.5, rtol=1e-6)
        power = np.abs(np.fft.rfft(x)) ** 2
        f = np.fft.rfftfreq(len(x), d=1.0 / FRAME_RATE_HZ)
        inside = power[(f >= expect[0] - 0.05) & (f <= expect[1] + 0.05)].sum()
        assert inside / power.sum() > 0.95, (band, inside / power.sum())


def test_default_hand_motion_keeps_the_sweep_dominant_per_frame():
    cfg = SimConfig.from_dict({**QUIET, "lean_deg": [0.0, 0.0]})
    assert cfg.tremor_hz == (8.0, 12.0) and cfg.tremor_mm == pytest.approx(0.06) and cfg.wobble_deg == 1.0
    phantom = make_phantom(3, 0)
    geo = fan_geometry(SIZE, scaled_S(SIZE))
    still = SimConfig.from_dict(
        {**QUIET, "lean_deg": [0.0, 0.0], "tremor_deg": 0.0, "tremor_mm": 0.0, "wobble_deg": 0.0, "wobble_mm": 0.0}
    )
    name = Protocol.parse("RH_Par_L_DtP")
    moving = simulate_sweep(phantom, name, 200, cfg, np.random.default_rng(1), geo.face_centre)
    nominal = simulate_sweep(phantom, name, 200, still, np.random.default_rng(1), geo.face_centre)
    face = lambda s: (s.poses @ np.r_[geo.face_centre, 1.0])[:, :3]  # noqa: E731
    jitter = face(moving) - face(nominal)  # what the hand adds, mm
    # tremor (+-0.06 mm peak) plus wobble (+-0.5 mm peak, rotations about the face add nothing here)
    assert 0.1 < np.abs(jitter).max() < 1.0
    step = np.linalg.norm(np.diff(face(moving), axis=0), axis=1)
    extra = np.linalg.norm(np.diff(jitter, axis=0), axis=1)
    assert np.median(extra) < 0.3 * np.median(step)  # the sweep (0.4-0.6 mm/frame) dominates each frame
    # the earlier 1.5 deg / 0.3 mm tremor at 1-4 Hz jitters the probe by more than the sweep
    hard = SimConfig.from_dict({**QUIET, **HARD})
    old = simulate_sweep(phantom, name, 200, hard, np.random.default_rng(1), geo.face_centre)
    rot_old = np.abs(np.rad2deg(_local_params(old)[:, :3])).mean()
    rot_new = np.abs(np.rad2deg(_local_params(moving)[:, :3])).mean()
    assert rot_old > 3 * rot_new


def test_lean_follows_the_signed_velocity_with_a_lag():
    v = np.r_[np.full(40, 0.5), np.full(40, -0.5)]  # forward, then a reversal
    lean = lean_angle(v, 0.5, 3.0, 0.3)
    assert lean[0] < 1.0 and 2.9 < lean[39] <= 3.0  # starts upright, settles at +3 deg
    assert lean[40] > 0 and -3.0 <= lean[-1] < -2.9  # flips over a few frames, not at once
    assert np.abs(lean_angle(3 * v, 0.5, 3.0, 0.3)).max() <= 3.0  # a rapid burst does not tip it over
    # Per: a tilt about -e_x; Par: an in-plane rotation about +e_z
    assert np.all(drag_tilt(v, 0.5, 3.0, 0.3, "Per")[:, 1:] == 0) and np.all(
        drag_tilt(v, 0.5, 3.0, 0.3, "Par")[:, :2] == 0
    )


@pytest.mark.parametrize("plane", ["Per", "Par"])
def test_probe_leans_into_the_direction_of_travel(plane):
    """The handle leads: the depth axis e_y tilts away from the travel direction, for DtP and PtD."""
    still = {
        **QUIET,
        "tremor_deg": 0.0,
        "tremor_mm": 0.0,
        "wobble_deg": 0.0,
        "wobble_mm": 0.0,
        "habit_tilt_deg": [0, 0],
    }
    cfg = SimConfig.from_dict({**still, "lean_deg": [3.0, 3.0]})
    flat = SimConfig.from_dict({**still, "lean_deg": [0.0, 0.0]})
    phantom = make_phantom(3, 0)
    geo = fan_geometry(SIZE, scaled_S(SIZE))
    for direction in ("DtP", "PtD"):
        p = Protocol.parse(f"RH_{plane}_L_{direction}")
        lean = simulate_sweep(phantom, p, 60, cfg, np.random.default_rng(2), geo.face_centre)
        up = simulate_sweep(phantom, p, 60, flat, np.random.default_rng(2), geo.face_centre)
        face = (lean.poses @ np.r_[geo.face_centre, 1.0])[:, :3]
        travel = face[-1] - face[30]
        travel /= np.linalg.norm(travel)
        e_y_lean, e_y_up = lean.poses[-1, :3, 1], up.poses[-1, :3, 1]
        tilt = np.rad2deg(np.arccos(np.clip(e_y_lean @ e_y_up, -1, 1)))
        assert 2.5 < tilt < 3.5, (direction, tilt)
        assert (e_y_lean - e_y_up) @ travel < 0, direction  # depth axis trails: the handle leads
        np.testing.assert_allclose(
            face, (up.poses @ np.r_[geo.face_centre, 1.0])[:, :3], atol=1e-9
        )  # pivot on the skin


def test_anatomy_changes_along_the_arm_towards_the_wrist():
    import torch

    on = make_phantom(5, 1, bone_rise=(0.6, 0.6), tendon_echo=(0.8, 0.8), consistent_pennation=True)
    off = make_phantom(5, 1)
    assert on.anatomy.bones == off.anatomy.bones and on.anatomy.half_width == off.anatomy.half_width  # same subject
    assert all(p < 0 for p in on.anatomy.pennation)
    assert np.allclose(np.abs(on.anatomy.pennation), np.abs(off.anatomy.pennation))
    w = torch.tensor([-60.0, 0.0, 60.0])
    deep = on.arm.deep_scale(w).numpy()
    np.testing.assert_allclose(deep, [1 - 0.6 * 0.4, 1.0, 1 + 0.6 * 0.4])  # shallower towards the wrist (w < 0)
    np.testing.assert_allclose(off.arm.deep_scale(w).numpy(), 1.0)
    # the muscle's echo: brighter towards the wrist by exp(0.8 * 60 / 100) against mid-arm
    bone = on.anatomy.bones[0]
    u = torch.full((3,), float(bone.u0) - 14.0)  # beside the bone, in the muscle
    v = on.arm.skin_top(u, w) - 9.0
    no_tendon = make_phantom(5, 1, bone_rise=(0.6, 0.6), tendon_echo=(0.0, 0.0), consistent_pennation=True)
    ratio = (on.arm.tissue(u, v, w, blur_mm=0.5).diffuse / no_tendon.arm.tissue(u, v, w, blur_mm=0.5).diffuse).numpy()
    np.testing.assert_allclose(ratio, np.exp(-0.8 * w.numpy() / 100.0), rtol=1e-4)


def test_hard_synthetic_overlay_is_the_earlier_regime():
    cfg = SimConfig.from_dict(HARD)
    assert (cfg.tremor_deg, cfg.tremor_mm, cfg.tremor_hz) == (1.5, 0.3, (1.0, 4.0))
    assert cfg.wobble_deg == 0 and cfg.wobble_mm == 0 and cfg.lean_deg == (0.0, 0.0)
    assert cfg.bone_rise == (0.0, 0.0) and cfg.tendon_echo == (0.0, 0.0) and not cfg.consistent_pennation
    assert cfg.path_length_mm == 0 and cfg.protocol_design == "half_fraction"
    # no random draw for a term that is off: the sweep equals one built without those terms' code paths
    phantom = make_phantom(2024, 0)
    geo = fan_geometry(SIZE, scaled_S(SIZE))
    a = simulate_sweep(phantom, Protocol.parse("LH_Per_C_PtD"), 50, cfg, np.random.default_rng(9), geo.face_centre)
    rng = np.random.default_rng(9)
    b = simulate_sweep(phantom, Protocol.parse("LH_Per_C_PtD"), 50, cfg, rng, geo.face_centre)
    after = rng.standard_normal()
    c_rng = np.random.default_rng(9)
    simulate_sweep(
        phantom,
        Protocol.parse("LH_Per_C_PtD"),
        50,
        SimConfig.from_dict({**HARD, "wobble_mm": 0.1}),
        c_rng,
        geo.face_centre,
    )
    np.testing.assert_array_equal(a.poses, b.poses)
    assert c_rng.standard_normal() != after  # switching the wobble on draws; off, it does not


def test_bad_ranges_are_rejected():
    with pytest.raises(ValueError, match="lean_deg"):
        SimConfig.from_dict({"lean_deg": [3.0, 1.0]})
    with pytest.raises(ValueError, match="bone_rise"):
        SimConfig.from_dict({"bone_rise": [-0.1, 0.2]})


def test_habitual_tilt_keeps_its_side_and_moves_the_speckle_axially_with_the_travel():
    """Unlike the drag tilt, the habitual tilt points towards the elbow in DtP and PtD sweeps alike,
    so a Per sweep's axial image motion (ty) takes the sign of its elevational motion (tz): the
    direction cue that the mirror-symmetric drag tilt cannot give."""
    still = {**QUIET, "tremor_deg": 0.0, "tremor_mm": 0.0, "wobble_deg": 0.0, "wobble_mm": 0.0, "lean_deg": [0, 0]}
    tilted = SimConfig.from_dict({**still, "habit_tilt_deg": [10.0, 10.0]})
    upright = SimConfig.from_dict({**still, "habit_tilt_deg": [0.0, 0.0]})
    phantom = make_phantom(3, 0)
    geo = fan_geometry(SIZE, scaled_S(SIZE))
    ratios = {}
    for direction in ("DtP", "PtD"):
        p = Protocol.parse(f"RH_Per_L_{direction}")
        tilt = simulate_sweep(phantom, p, 60, tilted, np.random.default_rng(2), geo.face_centre)
        up = simulate_sweep(phantom, p, 60, upright, np.random.default_rng(2), geo.face_centre)
        angle = np.rad2deg(np.arccos(np.clip(tilt.poses[-1, :3, 1] @ up.poses[-1, :3, 1], -1, 1)))
        assert 9.5 < angle < 10.5, (direction, angle)
        ty, tz = _local_params(tilt)[:, 4], _local_params(tilt)[:, 5]
        ratios[direction] = np.median(ty / tz)  # -tan(tilt): the same for both directions
        assert np.abs(np.median(_local_params(up)[:, 4] / _local_params(up)[:, 5])) < 0.02  # upright: no drift
        assert np.sign(np.median(tz)) == (1 if direction == "DtP" else -1)
    np.testing.assert_allclose(list(ratios.values()), -np.tan(np.deg2rad(10.0)), rtol=0.1)


def test_curved_paths_turn_the_probe_as_slowly_as_a_real_sweep():
    """An S path laid out over a real sweep's 250 mm turns the probe (yaw about the depth axis, a2)
    by at most ~0.3 deg/frame; fitted into the short sweep itself (path_length_mm: 0, the earlier
    simulator) the same S turns it by > 1 deg/frame, four times a real S-curve."""
    still = {**QUIET, "tremor_deg": 0.0, "tremor_mm": 0.0, "wobble_deg": 0.0, "wobble_mm": 0.0}
    still.update(lean_deg=[0, 0], habit_tilt_deg=[0, 0], speed_mm_per_frame=[0.5, 0.5])
    phantom = make_phantom(3, 0)
    geo = fan_geometry(SIZE, scaled_S(SIZE))
    protocol = Protocol.parse("RH_Per_S_DtP")
    yaw = {}
    for length in (250.0, 0.0):
        cfg = SimConfig.from_dict({**still, "path_length_mm": length})
        sweep = simulate_sweep(phantom, protocol, 120, cfg, np.random.default_rng(4), geo.face_centre)
        yaw[length] = np.degrees(np.abs(_local_params(sweep)[:, 1])).max()
    assert yaw[250.0] < 0.35, yaw
    assert yaw[0.0] > 1.0, yaw
