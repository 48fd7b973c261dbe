"""The built-in synthetic dataset: determinism, TUS-REC format and label maths, physics cues
(speed, speckle decorrelation, shadows), injected events and re-rendering at a pose."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ultrasodm.core import geometry
from ultrasodm.core.errors import DataError
from ultrasodm.data import io
from ultrasodm.data.validate import validate_dataset
from ultrasodm.simulate import (
    C_TUSREC,
    EVENT_CODES,
    LABELS,
    PROTOCOL_ORDER,
    FrameEffects,
    Protocol,
    SimConfig,
    load_phantom,
    make_phantom,
    protocols_for_subject,
    render,
    scaled_S,
    simulate_dataset,
    simulate_scan,
    simulate_sweep,
)
from ultrasodm.simulate.dataset import scan_sweep
from ultrasodm.simulate.events import event_labels
from ultrasodm.simulate.probe import fan_geometry
from ultrasodm.simulate.trajectory import probe_poses

TINY = {"n_subjects": 2, "scans_per_subject": 2, "n_frames": 24, "image_size": [48, 64], "landmarks_per_scan": 5}
SIZE = (48, 64)


@pytest.fixture(scope="module")
def exact_root(tmp_path_factory):
    """A tiny dataset whose stored poses are the exact render poses (no tracker noise)."""
    root = tmp_path_factory.mktemp("sim_exact")
    simulate_dataset(root, {**TINY, "tracker_noise_mm": 0.0}, verbose=False)
    return root


def _files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _world_pose(phantom, side, plane, u, w, size=SIZE):
    geo = fan_geometry(size, scaled_S(size))
    return phantom.world_from_q @ probe_poses(phantom.arm, side, plane, [u], [w], [[0.0, 1.0]], geo.face_centre)[0]


def _shift(pose, dx=0.0, dz=0.0):
    T = np.eye(4)
    T[0, 3], T[2, 3] = dx, dz
    return pose @ T


def _corr(a, b, mask):
    return float(np.corrcoef(a[mask].astype(float), b[mask].astype(float))[0, 1])


# --------------------------------------------------------------------------- determinism
def test_same_seed_gives_identical_bytes_and_other_seed_differs(tmp_path):
    cfg = {**TINY, "scans_per_subject": 1, "n_frames": 16, "image_size": [40, 48]}
    a = _files(simulate_dataset(tmp_path / "a", cfg, verbose=False) and tmp_path / "a")
    b = _files(simulate_dataset(tmp_path / "b", cfg, workers=2, verbose=False) and tmp_path / "b")
    assert a.keys() == b.keys() and len(a) == 6  # calib, 2 scans, 2 landmark files, sim_params
    assert all(a[k] == b[k] for k in a), [k for k in a if a[k] != b[k]]
    simulate_dataset(tmp_path / "c", cfg, seed=cfg.get("seed", 2024) + 1, verbose=False)
    c = _files(tmp_path / "c")
    scan = "frames_transfs/000/" + protocols_for_subject(0, 1)[0].name + ".h5"
    fa, ta = io.read_scan(tmp_path / "a" / scan)
    fc, tc = io.read_scan(tmp_path / "c" / scan)
    assert not np.array_equal(fa, fc) and not np.allclose(ta, tc)
    assert a["calib_matrix.csv"] == c["calib_matrix.csv"]  # the calibration is not random


# --------------------------------------------------------------------------- format + labels
def test_tusrec_layout_reads_back_and_passes_validation(exact_root):
    refs = io.list_scans(exact_root)
    assert [r.key for r in refs] == sorted(
        io.scan_key(f"{k:03d}", p.name) for k in range(2) for p in protocols_for_subject(k, 2)
    )
    S, C = io.read_calib(io.calib_path(exact_root))
    np.testing.assert_allclose(C, C_TUSREC)
    # pixels get bigger, millimetres stay: 64 x 48 px span the 640 x 480 frames' 146.8 x 106.1 mm
    np.testing.assert_allclose([S[0, 0] * 64, S[1, 1] * 48], [0.229389190673828 * 640, 0.220979690551758 * 480])
    for ref in refs:
        scan = io.load_scan(ref)
        assert scan.frames.dtype == np.uint8 and scan.frames.shape == (24, *SIZE)
        assert scan.events is not None and scan.events.shape == (24,) and scan.events.max() <= 5
        assert scan.landmarks.shape == (5, 3) and scan.landmarks[:, 0].min() >= 1
        assert np.all(scan.events[scan.landmarks[:, 0]] == 0)  # landmarks on event-free frames
        assert scan.frames[0][0, 0] == 0  # top-left corner is outside the fan
    report = validate_dataset(exact_root, min_frames=16)
    assert report["problems"] == [] and len(report["scans"]) == 4
    params = json.loads((exact_root / "sim_params.json").read_text())
    assert params["config"]["n_frames"] == 24 and sorted(params["subjects"]) == ["000", "001"]


def test_label_maths_recovers_the_true_relative_poses(exact_root, tmp_path):
    cfg = SimConfig.from_dict({**TINY, "tracker_noise_mm": 0.0})
    protocol = protocols_for_subject(1, 2)[1]
    phantom = load_phantom(exact_root, "001")
    true = scan_sweep(phantom, protocol, cfg, 1).poses  # P_i, rebuilt from the seeds without rendering
    _, tforms = io.read_scan(exact_root / "frames_transfs" / "001" / f"{protocol.name}.h5")
    glob = geometry.global_transforms(tforms, C_TUSREC)
    np.testing.assert_allclose(glob, np.linalg.inv(true[0])[None] @ true, atol=1e-9)
    # with tracker noise (default 0.1 mm) the labels stay within a few tenths of a millimetre
    noisy_root = tmp_path / "noisy"
    simulate_dataset(noisy_root, {**TINY, "n_subjects": 2}, verbose=False)
    _, noisy = io.read_scan(noisy_root / "frames_transfs" / "001" / f"{protocol.name}.h5")
    centre = scaled_S(SIZE) @ geometry.image_points(SIZE, "centre")
    err = np.linalg.norm((geometry.global_transforms(noisy, C_TUSREC) @ centre - glob @ centre)[:, :3, 0], axis=1)
    assert 0 < err.max() < 1.0
    R = noisy[:, :3, :3]
    np.testing.assert_allclose(np.swapaxes(R, 1, 2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)


def test_paired_design_sweeps_every_plane_both_ways_within_a_subject():
    names = {p.name for k in range(6) for p in protocols_for_subject(k, 4)}
    assert len(names) == 24  # six subjects x four scans use every protocol once
    for k in range(10):
        mine = protocols_for_subject(k, 4)
        assert len({p.arm for p in mine}) == 1 and {p.path for p in mine} == {"L", "C", "S"}
        # each plane in both directions: within a subject the direction is confounded with nothing
        assert sorted((p.plane, p.direction) for p in mine) == [
            ("Par", "DtP"),
            ("Par", "PtD"),
            ("Per", "DtP"),
            ("Per", "PtD"),
        ]
    assert {protocols_for_subject(k, 4)[0].arm for k in range(2)} == {"LH", "RH"}  # arms alternate


def test_half_fraction_design_is_the_earlier_assignment():
    names = {p.name for k in range(6) for p in protocols_for_subject(k, 4, "half_fraction")}
    assert len(names) == 24
    for k in range(10):
        mine = protocols_for_subject(k, 4, "half_fraction")
        assert {p.arm for p in mine} == {"LH", "RH"} and {p.plane for p in mine} == {"Par", "Per"}
        assert {p.direction for p in mine} == {"DtP", "PtD"} and {p.path for p in mine} == {"L", "C", "S"}
        # the confound the paired design removes: the arm decides each plane's direction
        per = {p.arm: p.direction for p in mine if p.plane == "Per"}
        assert per["LH"] != per["RH"]
    with pytest.raises(ValueError, match="protocol_design"):
        protocols_for_subject(0, 4, "random")
    assert Protocol.parse("RH_Per_S_PtD").name == "RH_Per_S_PtD" and len(PROTOCOL_ORDER) == 24
    with pytest.raises(ValueError):
        Protocol.parse("RH_Oblique_S_PtD")


# --------------------------------------------------------------------------- trajectories
def test_sweep_speed_within_range_and_probe_on_skin():
    # the nominal sweep: no hand motion on top (tremor, wobble, lean), no reversals or events
    cfg = SimConfig.from_dict(
        {
            "tremor_deg": 0.0,
            "tremor_mm": 0.0,
            "wobble_deg": 0.0,
            "wobble_mm": 0.0,
            "lean_deg": [0.0, 0.0],
            "reversals_per_100_frames": 0.0,
            "events": {"rapid_motion": 0, "poor_contact": 0, "gain": 0, "slip": 0},
        }
    )
    phantom = make_phantom(3, 0)
    geo = fan_geometry(SIZE, scaled_S(SIZE))
    for i, name in enumerate(["LH_Par_C_DtP", "RH_Per_S_PtD", "RH_Par_L_PtD"]):
        sweep = simulate_sweep(phantom, Protocol.parse(name), 60, cfg, np.random.default_rng(i), geo.face_centre)
        face = (sweep.poses @ np.r_[geo.face_centre, 1.0])[:, :3]
        step = np.linalg.norm(np.diff(face, axis=0), axis=1)
        assert 0.4 - 0.01 <= step.min() and step.max() <= 0.6 + 0.01, (name, step.min(), step.max())
        q = (phantom.q_from_world @ np.c_[face, np.ones(len(face))].T).T
        import torch

        u, v, w = phantom.q_to_arm(*(torch.from_numpy(q[:, j]) for j in range(3)))
        depth = phantom.arm.skin_depth(u, v, w).numpy()
        np.testing.assert_allclose(depth, 0.5, atol=0.05)  # face centre pressed 0.5 mm into the skin
        direction = 1 if name.endswith("DtP") else -1  # DtP: towards the elbow (+w)
        assert direction * (w[-1] - w[0]) > 0.8 * 59 * 0.4


def test_tremor_and_reversals_keep_the_mean_speed():
    cfg = SimConfig.from_dict(
        {"events": {"rapid_motion": 0, "poor_contact": 0, "gain": 0, "slip": 0}, "reversals_per_100_frames": 3.0}
    )
    phantom = make_phantom(3, 1)
    geo = fan_geometry(SIZE, scaled_S(SIZE))
    sweep = simulate_sweep(phantom, Protocol.parse("LH_Per_L_DtP"), 120, cfg, np.random.default_rng(5), geo.face_centre)
    assert (sweep.path_speed < 0).any(), "a reversal goes backwards"
    steady = [i for i in range(1, 120) if not any(i in iv.frames for iv in sweep.intervals)]
    assert np.all((sweep.path_speed[steady] >= 0.4) & (sweep.path_speed[steady] <= 0.6))
    face = (sweep.poses @ np.r_[geo.face_centre, 1.0])[:, :3]
    step = np.linalg.norm(np.diff(face, axis=0), axis=1)
    assert np.std(step) > 0.02  # hand motion and reversals make the frame-to-frame motion irregular
    assert 0.3 < np.median(step) < 0.8


# --------------------------------------------------------------------------- speckle, anatomy
def test_speckle_decorrelates_out_of_plane_faster_than_in_plane():
    size = (60, 80)
    S = scaled_S(size)
    phantom = make_phantom(7, 0)
    pose = _world_pose(phantom, 1, "Par", 3.0, 0.0, size)
    offsets = [0.0, 0.25, 0.5, 1.0, 2.0, 4.0]
    poses = [_shift(pose, dz=d) for d in offsets] + [_shift(pose, dx=2 * S[0, 0])]
    frames, maps = render(phantom, np.stack(poses), size, S, return_maps=True)
    roi = (maps.label[0] == LABELS["muscle"]) & (maps.transmission[0] > 0.3)
    assert roi.sum() > 200
    corr = [_corr(frames[0], f, roi) for f in frames[: len(offsets)]]
    assert all(a > b for a, b in zip(corr, corr[1:])), corr  # monotone in the elevational offset
    assert corr[4] < 0.5, corr  # 2 mm out of plane: speckle has decorrelated
    # 2 pixels (3.7 mm) in plane, compensated by shifting the image back: still the same speckle
    m = roi[:, 2:] & roi[:, :-2]
    assert _corr(frames[0][:, 2:], frames[-1][:, :-2], m) > 0.95


def test_left_arm_is_the_mirror_image_of_the_right_arm():
    phantom = make_phantom(11, 2)
    S = scaled_S(SIZE)
    _, right = render(phantom, _world_pose(phantom, 1, "Per", 2.0, 10.0)[None], SIZE, S, return_maps=True)
    _, left = render(phantom, _world_pose(phantom, -1, "Per", 2.0, 10.0)[None], SIZE, S, return_maps=True)
    assert np.mean(left.label[0] == right.label[0][:, ::-1]) > 0.99
    assert np.mean(left.label[0] == right.label[0]) < 0.95  # and not simply the same image


def test_bone_casts_an_acoustic_shadow():
    phantom = make_phantom(5, 0)
    S = scaled_S(SIZE)
    # longitudinal (Par) planes across the arm; the skin's curvature tilts them, so look for the
    # one that cuts the radius most
    candidates = np.stack([_world_pose(phantom, 1, "Par", u, 0.0) for u in np.linspace(0.0, 24.0, 25)])
    frames, maps = render(phantom, candidates, SIZE, S, return_maps=True)
    best = int(np.argmax((maps.label == LABELS["bone_surface"]).sum(axis=(1, 2))))
    frames, lab, trans = frames[best : best + 1], maps.label[best], maps.transmission[best]
    surface = lab == LABELS["bone_surface"]
    assert surface.sum() > 10
    col = np.flatnonzero(surface.any(axis=0))[len(np.flatnonzero(surface.any(axis=0))) // 2]
    top = np.flatnonzero(surface[:, col])[0]
    assert frames[0][top, col] > 150  # bright cortex
    below = slice(top + 4, top + 12)
    assert trans[below, col].max() < 0.05 and frames[0][below, col].mean() < 40  # dark shadow


# --------------------------------------------------------------------------- events
def test_events_are_labelled_where_injected_and_visible():
    cfg = SimConfig.from_dict(
        {
            **TINY,
            "n_frames": 80,
            "tracker_noise_mm": 0.0,
            "reversals_per_100_frames": 0.0,
            "events": {"rapid_motion": 1.5, "poor_contact": 1.5, "gain": 1.5, "slip": 1.5},
        }
    )
    phantom = make_phantom(cfg.seed, 0)
    S = scaled_S(SIZE)
    geo = fan_geometry(SIZE, S)
    seen, darkened = set(), 0
    for k in range(6):
        protocol = Protocol.parse(["RH_Per_L_DtP", "LH_Par_C_PtD"][k % 2])
        scan = simulate_scan(phantom, protocol, cfg, np.random.default_rng(100 + k))
        sweep, events = scan.sweep, scan.events
        np.testing.assert_array_equal(events, event_labels(sweep.intervals, 80))
        clean = render(phantom, sweep.poses, SIZE, S)  # the same poses without image effects
        quiet = events == 0
        np.testing.assert_array_equal(scan.frames[quiet], clean[quiet])
        for iv in sweep.intervals:
            f = list(iv.frames)
            assert np.all(events[f] == iv.code)
            seen.add(iv.kind)
            if iv.kind == "poor_contact":
                # the lost wedge (outer 15 % of the fan on that side) is much darker than without the event
                side = geo.pix_theta * iv.params["side"] > geo.half_angle * 0.7
                wedge = side & geo.mask
                before = clean[f][:, wedge].mean()
                if before > 10:  # only where that edge of the fan shows tissue without the event
                    assert scan.frames[f][:, wedge].mean() < 0.5 * before
                    darkened += 1
                other = geo.pix_theta * iv.params["side"] < 0  # the other half of the fan is untouched
                np.testing.assert_array_equal(scan.frames[f][:, other], clean[f][:, other])
            elif iv.kind == "gain":
                ratio = scan.frames[f].astype(float).sum() / clean[f].astype(float).sum()
                assert abs(ratio - iv.params["factor"]) < 0.12, (ratio, iv.params)
            elif iv.kind == "rapid_motion":
                assert np.all(sweep.path_speed[f] >= 3 * 0.4)
                assert not np.array_equal(scan.frames[f], clean[f])  # motion blur
                lap = lambda x: np.abs(np.diff(x.astype(float), 2, axis=1)).mean()  # noqa: E731
                assert lap(scan.frames[f]) < lap(clean[f])  # blur removes fine detail
            elif iv.kind == "slip":
                ex = sweep.poses[iv.start - 1][:3, 0]  # image x axis in the world
                jump = sweep.poses[iv.start + iv.length - 1][:3, 3] - sweep.poses[iv.start - 1][:3, 3]
                along = float(ex @ jump) * iv.params["side"]
                assert along > 0.5 * iv.params["distance_mm"], (along, iv.params)
                assert events[iv.start] == EVENT_CODES["slip_left" if iv.params["side"] < 0 else "slip_right"]
    assert seen >= {"rapid_motion", "poor_contact", "gain", "slip"}, seen
    assert darkened > 0, "no poor-contact event over tissue to check"


def test_contact_loss_darkens_only_its_side():
    phantom = make_phantom(2, 0)
    S = scaled_S(SIZE)
    geo = fan_geometry(SIZE, S)
    pose = _world_pose(phantom, 1, "Per", 0.0, 0.0)[None]
    base = render(phantom, pose, SIZE, S)[0].astype(float)
    lost = render(phantom, pose, SIZE, S, effects=FrameEffects(wedge_side=np.array([-1]), wedge_frac=np.array([0.4])))[
        0
    ]
    left = geo.mask & (geo.pix_theta < -0.5 * geo.half_angle)
    right = geo.mask & (geo.pix_theta > 0.1)
    assert lost[left].mean() < 0.4 * base[left].mean()
    np.testing.assert_array_equal(lost[right], base[right])


# --------------------------------------------------------------------------- re-rendering
def test_render_at_stored_pose_reproduces_event_free_frames(exact_root):
    S, C = io.read_calib(io.calib_path(exact_root))
    for ref in io.list_scans(exact_root):
        scan = io.load_scan(ref)
        again = render(load_phantom(exact_root, ref.subject), scan.tforms @ C, scan.frames.shape[1:], S)
        quiet = scan.events == 0
        assert quiet.sum() >= 10
        diff = np.abs(again[quiet].astype(int) - scan.frames[quiet].astype(int))
        assert np.mean(diff == 0) > 0.999 and diff.max() <= 2  # float rounding of P C^-1 C at most


def test_load_phantom_errors_name_the_file(tmp_path, exact_root):
    with pytest.raises(DataError, match="sim_params.json"):
        load_phantom(tmp_path, "000")
    with pytest.raises(DataError, match="no subject 007"):
        load_phantom(exact_root, "007")
    # a config dict gives the same phantom as the dataset root
    a = load_phantom(exact_root, 1)
    b = load_phantom({**TINY, "tracker_noise_mm": 0.0}, "001")
    np.testing.assert_array_equal(a.world_from_q, b.world_from_q)


def test_held_out_subjects_come_from_their_own_seed(tmp_path):
    """The held-out test subjects are rendered after the others from simulate.test_seed: the other
    subjects' files are byte-identical to a dataset without them, the held-out ones differ from the
    subjects the main seed would have made at their index, and their phantoms rebuild (re-rendering)."""
    cfg = {**TINY, "scans_per_subject": 1, "n_frames": 16, "image_size": [40, 48], "tracker_noise_mm": 0.0}
    simulate_dataset(tmp_path / "plain", {**cfg, "n_subjects": 3}, verbose=False)
    simulate_dataset(tmp_path / "held", {**cfg, "n_subjects": 2, "test_subjects": 1, "test_seed": 77}, verbose=False)
    plain, held = _files(tmp_path / "plain"), _files(tmp_path / "held")
    assert plain.keys() == held.keys()
    for k in plain:
        if "/000/" in k or "/001/" in k or k.endswith(("landmark_000.h5", "landmark_001.h5")):
            assert plain[k] == held[k], k  # the same subjects as without a held-out set
    scan = "frames_transfs/002/" + protocols_for_subject(2, 1)[0].name + ".h5"
    assert plain[scan] != held[scan]  # another seed at index 2
    params = json.loads((tmp_path / "held" / "sim_params.json").read_text())
    assert params["held_out_subjects"] == ["002"]
    assert params["subjects"]["002"]["seed"] == 77 and params["subjects"]["001"]["seed"] == cfg.get("seed", 2024)
    S, C = io.read_calib(io.calib_path(tmp_path / "held"))
    ref = next(r for r in io.list_scans(tmp_path / "held") if r.subject == "002")
    data = io.load_scan(ref)
    again = render(load_phantom(tmp_path / "held", "002"), data.tforms @ C, data.frames.shape[1:], S)
    quiet = data.events == 0
    assert np.mean(np.abs(again[quiet].astype(int) - data.frames[quiet].astype(int)) <= 2) > 0.999
