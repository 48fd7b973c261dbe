"""Metrics (docs: ../shared/docs/metrics.md) against hand-computed answers and brute-force loops."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from ultrasodm.bench.metrics import run_benchmark, synthetic_scan
from ultrasodm.core.errors import DataError
from ultrasodm.core.geometry import chain_local, global_to_local, global_transforms, params_to_matrix
from ultrasodm.metrics import (
    TRAJECTORY_KEYS,
    ddf_chunks,
    hausdorff,
    landmark_ddf,
    read_per_scan_table,
    scan_metrics,
    summarise,
    trajectory_metrics,
    tusrec_metrics,
    write_per_scan_table,
    write_summary,
)
from ultrasodm.metrics.tusrec import _pixel_errors

S = np.diag([0.25, 0.2, 1.0, 1.0])  # anisotropic on purpose: x and y must not be swapped
SIZE = (30, 40)  # (H, W)
C_TUSREC = np.array(
    [
        [0.231064671309448, -0.21805203504134, 0.948189025293473, -70.7413291931152],
        [-0.190847036221471, -0.965787272832032, -0.175591436013112, -80.6505661010742],
        [0.954036962825936, -0.140386087807861, -0.264773903381482, -46.1766223907471],
        [0, 0, 0, 1],
    ]
)


# --------------------------------------------------------------------------- helpers
def translation(v) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = v
    return T


def rotation(axis: str, degrees: float) -> np.ndarray:
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    R = np.eye(4)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def straight_sweep(n: int, step: float, direction=(1.0, 0.0, 0.0)) -> np.ndarray:
    """T_{0<-i} = translation by i * step along ``direction`` (unit)."""
    return np.stack([translation(i * step * np.asarray(direction)) for i in range(n)])


def random_trajectory(n: int, seed: int, noise: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(ground truth, prediction) global transforms: smooth sweep, prediction with local errors."""
    rng = np.random.default_rng(seed)
    local = np.concatenate([rng.normal(0, 0.02, (n - 1, 3)), rng.normal(0, 0.4, (n - 1, 3)) + [0, 0, 0.6]], 1)
    err = np.concatenate([rng.normal(0, 0.01, (n - 1, 3)), rng.normal(0, 0.2, (n - 1, 3))], 1)
    return chain_local(params_to_matrix(local)), chain_local(params_to_matrix(local + noise * err))


def random_rigid(rng) -> np.ndarray:
    return translation(rng.normal(0, 100, 3)) @ params_to_matrix(np.r_[rng.uniform(-np.pi, np.pi, 3), 0, 0, 0])


def random_landmarks(rng, n_frames, size, n=12) -> np.ndarray:
    H, W = size
    return np.stack([rng.integers(1, n_frames, n), rng.integers(1, W + 1, n), rng.integers(1, H + 1, n)], 1)


def pixel_mm(x, y) -> np.ndarray:
    return S @ np.array([x, y, 0.0, 1.0])


# Brute force, one pixel / frame at a time, straight from tusrec_format.md (D = T S p - S p).
def brute_ddf(T, H, W) -> np.ndarray:
    cols = [(T @ pixel_mm(x, y) - pixel_mm(x, y))[:3] for y in range(1, H + 1) for x in range(1, W + 1)]
    return np.array(cols).T  # (3, H*W), row by row


def brute_tusrec(gt, pred, H, W, landmarks):
    n = len(gt)
    loc = lambda T, i: np.linalg.inv(T[i - 1]) @ T[i]  # noqa: E731
    err = lambda A, B: np.linalg.norm(brute_ddf(A, H, W) - brute_ddf(B, H, W), axis=0).mean()  # noqa: E731
    g = [err(gt[i], pred[i]) for i in range(1, n)]
    l_ = [err(loc(gt, i), loc(pred, i)) for i in range(1, n)]
    gle, lle = [], []
    for f, x, y in landmarks:
        p = pixel_mm(x, y)
        gle.append(np.linalg.norm((gt[f] @ p - pred[f] @ p)[:3]))
        lle.append(np.linalg.norm((loc(gt, f) @ p - loc(pred, f) @ p)[:3]))
    return {"GPE": np.mean(g), "LPE": np.mean(l_), "GLE": np.mean(gle), "LLE": np.mean(lle)}


def brute_trajectory(gt, pred, H, W):
    """Loop version of the default trajectory metrics, written independently of the module."""
    n = len(gt)
    pos = lambda T, x, y: (T @ pixel_mm(x, y))[:3]  # noqa: E731
    corners = [(1, 1), (W, 1), (1, H), (W, H)]
    de = np.mean([np.linalg.norm(pos(gt[i], *c) - pos(pred[i], *c)) for i in range(1, n) for c in corners])
    per_point = {k: [] for k in ("FD", "FDR", "ADR", "MD", "SD", "HD")}
    for px in [((W + 1) / 2, (H + 1) / 2), (1, 1), (W, 1)]:
        g = np.array([pos(gt[i], *px) for i in range(n)])
        q = np.array([pos(pred[i], *px) for i in range(n)])
        d = [np.linalg.norm(g[i] - q[i]) for i in range(n)]
        L = [0.0]
        for i in range(1, n):
            L.append(L[-1] + np.linalg.norm(g[i] - g[i - 1]))
        per_point["FD"].append(d[-1])
        per_point["FDR"].append(100 * d[-1] / L[-1])
        per_point["ADR"].append(np.mean([100 * d[i] / L[i] for i in range(1, n) if L[i] >= 0.1]))
        per_point["MD"].append(max(d[1:]))
        per_point["SD"].append(sum(d[1:]))
        D = cdist(g, q)
        per_point["HD"].append(max(D.min(axis=1).max(), D.min(axis=0).max()))
    angles = []
    for i in range(1, n):
        ax = []
        for T in (gt[i], pred[i]):
            tl, tr, c = pos(T, 1, 1), pos(T, W, 1), pos(T, (W + 1) / 2, (H + 1) / 2)
            x = (tr - tl) / np.linalg.norm(tr - tl)
            y = c - (tl + tr) / 2
            y /= np.linalg.norm(y)
            z = np.cross(x, y)
            ax.append([x, y, z / np.linalg.norm(z)])
        for a, b in zip(*ax):
            angles.append(math.degrees(math.acos(np.clip(np.dot(a, b), -1, 1))))
    return {"DE": de, **{k: np.mean(v) for k, v in per_point.items()}, "MEA": np.mean(angles)}


def assert_metrics_close(a: dict, b: dict, keys=None, rtol=1e-9, atol=1e-9):
    for k in keys or b:
        assert a[k] == pytest.approx(b[k], rel=rtol, abs=atol), k


# --------------------------------------------------------------------------- trajectory metrics
def test_perfect_prediction_gives_zero_errors_and_score_one():
    gt, _ = random_trajectory(20, seed=1)
    traj = trajectory_metrics(gt, gt.copy(), S, SIZE)
    assert all(traj[k] == 0.0 for k in TRAJECTORY_KEYS), traj
    tus = tusrec_metrics(gt, gt.copy(), S, SIZE, random_landmarks(np.random.default_rng(0), 20, SIZE))
    for k in ("GPE", "LPE", "GLE", "LLE"):
        assert tus[k] == 0.0 and tus[f"{k}_score"] == 1.0
    assert tus["final_score"] == 1.0


def test_identity_prediction_of_known_translation():
    # Ground truth moves 0.5 mm per frame along z: every DDF is the frame's translation, so the
    # identity prediction's errors are the mean translation (global) and the step (local).
    n, step = 11, 0.5
    gt = straight_sweep(n, step, (0, 0, 1))
    ident = np.broadcast_to(np.eye(4), gt.shape)
    tus = tusrec_metrics(gt, ident, S, SIZE, [[3, 1, 1], [10, 40, 30]])
    assert tus["GPE"] == pytest.approx(step * np.mean(np.arange(1, n)))
    assert tus["LPE"] == pytest.approx(step)
    assert tus["GLE"] == pytest.approx(step * (3 + 10) / 2)
    assert tus["LLE"] == pytest.approx(step)
    for k in ("GPE", "LPE", "GLE", "LLE"):
        assert tus[f"{k}_identity"] == tus[k] and tus[f"{k}_score"] == 0.0
    assert tus["final_score"] == 0.0
    traj = trajectory_metrics(gt, ident, S, SIZE)
    assert traj["FD"] == pytest.approx(step * (n - 1))
    assert traj["FDR"] == pytest.approx(100.0)  # drift equals the distance travelled
    assert traj["ADR"] == pytest.approx(100.0)
    assert traj["MEA"] == 0.0


def test_constant_offset():
    # Prediction = ground truth moved by h along z (perpendicular to the straight sweep along x)
    # for every frame i >= 1: every point drifts by exactly h.
    n, step, h = 9, 1.5, 2.0
    gt = straight_sweep(n, step)
    pred = gt.copy()
    pred[1:] = translation([0, 0, h]) @ gt[1:]
    m = trajectory_metrics(gt, pred, S, SIZE)
    assert m["DE"] == pytest.approx(h)
    assert m["FD"] == pytest.approx(h)
    assert m["MD"] == pytest.approx(h)
    assert m["SD"] == pytest.approx(h * (n - 1))
    assert m["FDR"] == pytest.approx(100 * h / (step * (n - 1)))
    assert m["ADR"] == pytest.approx(np.mean([100 * h / (step * i) for i in range(1, n)]))
    assert m["HD"] == pytest.approx(h)  # nearest ground-truth point of q_i is g_i itself
    assert m["MEA"] == pytest.approx(0.0, abs=1e-12)
    tus = tusrec_metrics(gt, pred, S, SIZE, [[2, 5, 5], [8, 1, 30]])
    assert tus["GPE"] == pytest.approx(h) and tus["GLE"] == pytest.approx(h)
    # Only T_{0<-1} is wrong locally; every later local step is exact.
    assert tus["LPE"] == pytest.approx(h / (n - 1))
    assert tus["LLE"] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("axis", ["x", "y", "z"])
@pytest.mark.parametrize("theta", [5.0, 90.0])
def test_known_rotation_mean_angular_error(axis, theta):
    # Rotating every frame i >= 1 about one of its own image axes turns the two other frame axes
    # by theta and leaves that one alone: MEA = 2 theta / 3.
    gt, _ = random_trajectory(12, seed=2)
    pred = gt.copy()
    pred[1:] = gt[1:] @ rotation(axis, theta)
    assert trajectory_metrics(gt, pred, S, SIZE)["MEA"] == pytest.approx(2 * theta / 3, rel=1e-10)


def test_rotation_about_image_origin_gives_point_drifts():
    # pred = gt @ Rz(theta) rotates each frame in-plane about pixel (0, 0) (image-mm origin):
    # a point at distance r from it drifts by 2 r sin(theta / 2), on every frame.
    H, W = SIZE
    theta = 3.0
    gt = straight_sweep(6, 1.0, (0, 0, 1))
    pred = gt.copy()
    pred[1:] = gt[1:] @ rotation("z", theta)
    chord = lambda x, y: 2 * np.linalg.norm(pixel_mm(x, y)[:3]) * math.sin(math.radians(theta) / 2)  # noqa: E731
    centre = trajectory_metrics(gt, pred, S, SIZE, drift_points="centre")
    assert centre["FD"] == pytest.approx(chord((W + 1) / 2, (H + 1) / 2))
    ref = trajectory_metrics(gt, pred, S, SIZE)
    expected = np.mean([chord((W + 1) / 2, (H + 1) / 2), chord(1, 1), chord(W, 1)])
    assert ref["FD"] == pytest.approx(expected) and ref["MD"] == pytest.approx(expected)
    corners = np.mean([chord(1, 1), chord(W, 1), chord(1, H), chord(W, H)])
    assert ref["DE"] == pytest.approx(corners)


def test_trajectory_metrics_match_brute_force_loops():
    gt, pred = random_trajectory(25, seed=3, noise=1.0)
    m = trajectory_metrics(gt, pred, S, SIZE)
    assert_metrics_close(m, brute_trajectory(gt, pred, *SIZE), rtol=1e-9, atol=1e-7)


def test_two_frames():
    gt = straight_sweep(2, 2.0)
    pred = straight_sweep(2, 1.5)
    m = trajectory_metrics(gt, pred, S, SIZE)
    for k in ("DE", "FD", "MD", "SD", "HD"):
        assert m[k] == pytest.approx(0.5), k
    assert m["FDR"] == pytest.approx(25.0) and m["ADR"] == pytest.approx(25.0)
    tus = tusrec_metrics(gt, pred, S, SIZE, [[1, 3, 4]])
    for k in ("GPE", "LPE", "GLE", "LLE"):
        assert tus[k] == pytest.approx(0.5) and tus[f"{k}_score"] == pytest.approx(0.75)


def test_adr_skips_frames_with_tiny_path_length():
    # The probe rests for 3 frames (path 0), creeps 0.05 mm (still < 0.1 mm), then moves 1 mm per
    # frame; the prediction is off by 1 mm from frame 1 on. Frames with L_i < 0.1 mm are skipped.
    steps = [0.0, 0.0, 0.0, 0.05] + [1.0] * 6
    x = np.concatenate([[0.0], np.cumsum(steps)])
    gt = np.stack([translation([xi, 0, 0]) for xi in x])
    pred = gt.copy()
    pred[1:] = translation([0, 1.0, 0]) @ gt[1:]
    m = trajectory_metrics(gt, pred, S, SIZE)
    L = x[1:]
    expected = np.mean([100 * 1.0 / Li for Li in L if Li >= 0.1])
    assert np.isfinite(m["ADR"]) and m["ADR"] == pytest.approx(expected)
    assert m["FDR"] == pytest.approx(100 * 1.0 / x[-1])


def test_rates_are_nan_not_infinite_without_motion():
    gt = np.broadcast_to(np.eye(4), (5, 4, 4)).copy()
    pred = gt.copy()
    pred[1:] = translation([0.3, 0, 0])
    m = trajectory_metrics(gt, pred, S, SIZE)
    assert math.isnan(m["FDR"]) and math.isnan(m["ADR"])
    assert m["FD"] == pytest.approx(0.3) and m["SD"] == pytest.approx(1.2)
    tus = tusrec_metrics(gt, pred, S, SIZE)
    assert math.isnan(tus["GPE_score"]) and math.isnan(tus["final_score"])


def test_straight_line_denominator():
    # Out 5 mm and back: path length 10 mm, straight-line distance back to 0 at the end.
    x = np.array([0, 1, 2, 3, 4, 5, 4, 3, 2, 1, 0], dtype=float)
    gt = np.stack([translation([xi, 0, 0]) for xi in x])
    pred = gt.copy()
    pred[1:] = translation([0, 0, 0.5]) @ gt[1:]
    path = trajectory_metrics(gt, pred, S, SIZE)
    assert path["FDR"] == pytest.approx(100 * 0.5 / 10)
    assert path["ADR"] == pytest.approx(np.mean([100 * 0.5 / i for i in range(1, 11)]))
    straight = trajectory_metrics(gt, pred, S, SIZE, rate_denominator="straight")
    assert math.isnan(straight["FDR"])  # back at the start: no straight-line distance
    assert straight["ADR"] == pytest.approx(np.mean([100 * 0.5 / xi for xi in x[1:10]]))
    assert straight["FD"] == path["FD"]


def test_hausdorff_matches_scipy_brute_force_and_hand_case():
    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(40, 3)), rng.normal(size=(25, 3)) + 0.3
    D = cdist(a, b)
    assert hausdorff(a, b) == pytest.approx(max(D.min(axis=1).max(), D.min(axis=0).max()))
    # Two copies of a straight line of points 1 mm apart, shifted by half a step along it.
    line = np.stack([np.arange(10.0), np.zeros(10), np.zeros(10)], 1)
    assert hausdorff(line, line + [0.5, 0, 0]) == pytest.approx(0.5)
    assert hausdorff(line, line[:5]) == pytest.approx(5.0)  # not symmetric one way: max of both


# --------------------------------------------------------------------------- invariance
def test_metrics_invariant_to_rigid_change_of_world_frame():
    # Build raw tracker poses whose labels are known, then move the camera (world) rigidly.
    rng = np.random.default_rng(5)
    n = 15
    gt, pred = random_trajectory(n, seed=5, noise=1.0)
    base = random_rigid(rng)
    C_inv = np.linalg.inv(C_TUSREC)
    tforms_gt = base @ C_TUSREC @ gt @ C_inv  # T_{0<-i} of these is gt
    tforms_pred = base @ C_TUSREC @ pred @ C_inv
    world = random_rigid(rng)
    lm = random_landmarks(rng, n, SIZE)
    before = scan_metrics(global_transforms(tforms_gt, C_TUSREC), global_transforms(tforms_pred, C_TUSREC), S, SIZE, lm)
    after = scan_metrics(
        global_transforms(world @ tforms_gt, C_TUSREC), global_transforms(world @ tforms_pred, C_TUSREC), S, SIZE, lm
    )
    assert before["GPE"] > 0.1 and before["MEA"] > 0.1  # a real error, not a trivial zero
    assert_metrics_close(after, before, rtol=1e-7, atol=1e-8)
    assert_metrics_close(before, scan_metrics(gt, pred, S, SIZE, lm), rtol=1e-7, atol=1e-8)


def test_error_metrics_invariant_to_rigid_change_of_frame0_coordinates():
    # Applying one rigid A to both trajectories (A T_{0<-i}) preserves every distance and angle
    # between them, so all error metrics stay; the normalised scores do not (the identity
    # prediction is not moved by A), so they are not compared.
    rng = np.random.default_rng(6)
    gt, pred = random_trajectory(15, seed=6, noise=1.0)
    A = random_rigid(rng)
    lm = random_landmarks(rng, 15, SIZE)
    before = scan_metrics(gt, pred, S, SIZE, lm)
    after = scan_metrics(A @ gt, A @ pred, S, SIZE, lm)
    keys = list(TRAJECTORY_KEYS) + ["GPE", "LPE", "GLE", "LLE"]
    assert_metrics_close(after, before, keys=keys, rtol=1e-7, atol=1e-8)


# --------------------------------------------------------------------------- TUS-REC metrics, DDFs
@pytest.mark.parametrize("chunk_frames", [1, 2, 4, 100])
def test_tusrec_metrics_match_brute_force(chunk_frames):
    H, W = 3, 4
    gt, pred = random_trajectory(6, seed=7, noise=1.0)
    lm = random_landmarks(np.random.default_rng(7), 6, (H, W), n=5)
    got = tusrec_metrics(gt, pred, S, (H, W), lm, chunk_frames=chunk_frames)
    assert_metrics_close(got, brute_tusrec(gt, pred, H, W, lm), rtol=1e-10, atol=1e-12)
    ident = brute_tusrec(gt, np.broadcast_to(np.eye(4), gt.shape), H, W, lm)
    for k in ("GPE", "LPE", "GLE", "LLE"):
        assert got[f"{k}_identity"] == pytest.approx(ident[k], rel=1e-10)
        assert got[f"{k}_score"] == pytest.approx(1 - got[k] / ident[k], rel=1e-10)
    assert got["final_score"] == pytest.approx(np.mean([got[f"{k}_score"] for k in ("GPE", "LPE", "GLE", "LLE")]))


def test_pixel_errors_equal_the_differenced_ddfs_at_full_size_and_near_zero_error():
    # The quadratic form of tusrec._pixel_errors against the explicit DDFs of ddf_chunks, at the real
    # frame size and on a prediction whose error vanishes at one pixel (rotated about it): the case
    # where a sum of squares expanded in x and y loses the most digits.
    H, W = 120, 160
    gt, pred = random_trajectory(12, seed=11, noise=1.0)
    pivot = S @ np.array([37.0, 81.0, 0.0, 1.0])  # image mm of pixel (37, 81)
    about_pivot = translation(pivot[:3]) @ rotation("x", 2.0) @ rotation("z", 3.0) @ translation(-pivot[:3])
    pred[5] = gt[5] @ about_pivot
    for kind, (A, B) in {"global": (gt, pred), "local": (global_to_local(gt), global_to_local(pred))}.items():
        chunks = zip(*(ddf_chunks(T, S, (H, W), 4, kind=kind, dtype=np.float64) for T in (A, B)))
        diffs = np.concatenate([np.linalg.norm(d_gt - d_pred, axis=1) for (_, d_gt), (_, d_pred) in chunks])
        identity = np.concatenate(
            [np.linalg.norm(d, axis=1) for _, d in ddf_chunks(A, S, (H, W), 4, kind=kind, dtype=np.float64)]
        )
        error, identity_error = _pixel_errors(A, B, S, (H, W), 3, kind)
        assert error == pytest.approx(diffs.mean(), rel=1e-10)
        assert identity_error == pytest.approx(identity.mean(), rel=1e-10)
    assert np.linalg.norm(((gt[5] - pred[5]) @ pivot)[:3]) < 1e-12  # the pivot pixel's error is zero


def test_final_score_without_landmarks_averages_available_scores():
    gt, pred = random_trajectory(8, seed=8, noise=1.0)
    tus = tusrec_metrics(gt, pred, S, SIZE)
    assert "GLE" not in tus and "LLE_score" not in tus
    assert tus["final_score"] == pytest.approx((tus["GPE_score"] + tus["LPE_score"]) / 2)


@pytest.mark.parametrize("kind", ["global", "local"])
def test_ddf_chunks_cover_every_frame_and_match_brute_force(kind):
    H, W = 3, 5
    gt, _ = random_trajectory(8, seed=9)
    T = gt if kind == "global" else np.linalg.inv(gt[:-1]) @ gt[1:]
    chunks = list(ddf_chunks(T, S, (H, W), chunk_frames=3, kind=kind))
    assert [(c.start, c.stop) for c, _ in chunks] == [(0, 3), (3, 6), (6, 7)]
    assert all(d.dtype == np.float32 and d.shape[1:] == (3, H * W) for _, d in chunks)
    full = np.concatenate([d for _, d in chunks])  # (N-1, 3, H*W)
    first = 1 if kind == "global" else 0
    expected = np.stack([brute_ddf(T[r + first], H, W) for r in range(7)])
    np.testing.assert_allclose(full, expected, rtol=1e-6, atol=1e-5)
    f64 = np.concatenate([d for _, d in ddf_chunks(T, S, (H, W), 2, kind=kind, dtype=np.float64)])
    np.testing.assert_allclose(f64, expected, rtol=1e-12, atol=1e-12)


def test_landmark_ddf_global_and_local():
    gt, _ = random_trajectory(6, seed=10)
    lm = np.array([[1, 1, 1], [5, 40, 30], [3, 7, 2]])
    local = np.linalg.inv(gt[:-1]) @ gt[1:]
    for kind, T, index in [("global", gt, lambda f: gt[f]), ("local", local, lambda f: local[f - 1])]:
        got = landmark_ddf(T, S, lm, kind=kind, dtype=np.float64)
        expected = np.stack([(index(f) @ pixel_mm(x, y) - pixel_mm(x, y))[:3] for f, x, y in lm], 1)
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
    assert landmark_ddf(gt, S, lm).dtype == np.float32


@pytest.mark.parametrize(
    "landmarks, message",
    [([[0, 1, 1]], "frame indices"), ([[6, 1, 1]], "frame indices"), ([[2, 41, 1]], "x 1..40"),
     ([[2, 1, 0]], "y 1..30"), ([[2, 1.5, 1]], "whole numbers"), ([[2, 1]], "shape")],
)  # fmt: skip
def test_bad_landmarks_raise_data_error(landmarks, message):
    gt, pred = random_trajectory(6, seed=11)
    with pytest.raises(DataError, match=message):
        tusrec_metrics(gt, pred, S, SIZE, landmarks)


def test_bad_inputs_raise_one_line_errors():
    gt, pred = random_trajectory(6, seed=12)
    with pytest.raises(DataError, match="T_pred has 5 frames, T_gt has 6"):
        trajectory_metrics(gt, pred[:5], S, SIZE)
    with pytest.raises(DataError, match="at least 2"):
        tusrec_metrics(gt[:1], pred[:1], S, SIZE)
    bad = pred.copy()
    bad[3, 0, 0] = np.nan
    with pytest.raises(DataError, match="NaN"):
        trajectory_metrics(gt, bad, S, SIZE)
    with pytest.raises(DataError, match=r"\[N,4,4\]"):
        trajectory_metrics(gt[:, :3], pred[:, :3], S, SIZE)
    with pytest.raises(ValueError, match="drift_points"):
        trajectory_metrics(gt, pred, S, SIZE, drift_points="corners")
    with pytest.raises(ValueError, match="rate_denominator"):
        trajectory_metrics(gt, pred, S, SIZE, rate_denominator="euclid")


# --------------------------------------------------------------------------- tables
def test_per_scan_table_round_trip_and_summary(tmp_path):
    rows = [
        {"key": "sub000__LH_Par_L_DtP", "DE": 1.0, "GLE": 2.0},
        {"key": "sub001__RH_Per_C_PtD", "DE": 3.0},  # no landmarks: GLE missing
        {"key": "sub002__LH_Par_S_DtP", "DE": 5.0, "GLE": 4.0, "FDR": float("nan")},
    ]
    path = tmp_path / "m" / "test_per_scan.csv"
    write_per_scan_table(rows, path)
    table = read_per_scan_table(path)
    assert list(table.columns) == ["key", "DE", "GLE", "FDR"]
    assert list(table["key"]) == [r["key"] for r in rows]
    assert table["DE"].tolist() == [1.0, 3.0, 5.0] and math.isnan(table["GLE"][1])
    summary = summarise(table)
    assert summary["n_scans"] == 3
    assert summary["metrics"]["DE"] == {"mean": 3.0, "sd": 2.0, "n": 3}  # sample SD of 1, 3, 5
    assert summary["metrics"]["GLE"]["mean"] == 3.0 and summary["metrics"]["GLE"]["n"] == 2
    assert summary["metrics"]["FDR"] == {"mean": None, "sd": None, "n": 0}
    assert "key" not in summary["metrics"]
    out = tmp_path / "summary.json"
    write_summary(out, summary, variant="ultrasodm", seed=0, split="test")
    doc = json.loads(out.read_text())  # strict JSON: NaN would be written as null
    assert doc["variant"] == "ultrasodm" and doc["metrics"]["DE"]["sd"] == 2.0
    assert doc["metrics"]["FDR"]["mean"] is None
    assert not list(tmp_path.rglob("*.tmp"))


def test_per_scan_table_keeps_full_precision(tmp_path):
    value = 1 / 3 + 1e-15
    write_per_scan_table([{"key": "sub000__a", "GPE": value}], tmp_path / "t.csv")
    assert read_per_scan_table(tmp_path / "t.csv")["GPE"][0] == value


def test_per_scan_table_rejects_duplicate_or_missing_keys(tmp_path):
    with pytest.raises(DataError, match="more than once: sub000__a"):
        write_per_scan_table([{"key": "sub000__a", "DE": 1}, {"key": "sub000__a", "DE": 2}], tmp_path / "t.csv")
    with pytest.raises(DataError, match="no 'key'"):
        write_per_scan_table([{"DE": 1}], tmp_path / "t.csv")
    assert not (tmp_path / "t.csv").exists()


def test_scan_metrics_rows_summarise_over_scans():
    rows = []
    for seed in range(3):
        gt, pred = random_trajectory(10, seed=20 + seed, noise=1.0)
        rows.append({"key": f"sub{seed:03d}__scan", **scan_metrics(gt, pred, S, SIZE)})
    summary = summarise(rows)
    de = [r["DE"] for r in rows]
    assert summary["metrics"]["DE"]["mean"] == pytest.approx(np.mean(de))
    assert summary["metrics"]["DE"]["sd"] == pytest.approx(np.std(de, ddof=1))
    assert set(TRAJECTORY_KEYS) | {"GPE", "LPE", "final_score"} <= set(summary["metrics"])


# --------------------------------------------------------------------------- benchmark helpers
def test_synthetic_scan_is_seeded_and_well_formed():
    a = synthetic_scan(30, (48, 64), 7, seed=3)
    b = synthetic_scan(30, (48, 64), 7, seed=3)
    c = synthetic_scan(30, (48, 64), 7, seed=4)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.allclose(a[1], c[1])
    T_gt, T_pred, S_, lm = a
    assert T_gt.shape == T_pred.shape == (30, 4, 4) and lm.shape == (7, 3)
    np.testing.assert_allclose(S_[0, 0] * 64, 0.229389190673828 * 640)  # same mm per image width
    tusrec_metrics(T_gt, T_pred, S_, (48, 64), lm)  # landmarks valid for the image


def test_run_benchmark_writes_measurements(tmp_path):
    out = tmp_path / "bench.json"
    doc = run_benchmark(out, n_frames=12, image_size=(24, 32), n_landmarks=5, chunk_frames=4)
    saved = json.loads(out.read_text())
    assert saved["scan"]["n_frames"] == 12 and saved["chunk_frames"] == 4
    assert saved["wall_s"] > 0 and saved["peak_rss_mb"] >= saved["peak_rss_before_mb"] > 0
    assert saved["within_budget"] is True
    T_gt, T_pred, S_, lm = synthetic_scan(12, (24, 32), 5, seed=0)
    assert doc["metrics"]["GPE"] == pytest.approx(tusrec_metrics(T_gt, T_pred, S_, (24, 32), lm, chunk_frames=4)["GPE"])


def test_benchmark_cli_reports_bad_arguments_in_one_line(capsys, tmp_path):
    from ultrasodm.bench.metrics import main

    assert main(["--out", str(tmp_path / "b.json"), "--n-frames", "1"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: benchmark needs n_frames >= 2") and "\n" not in err
    assert not (tmp_path / "b.json").exists()
