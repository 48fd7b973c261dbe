"""Known-answer and round-trip tests of ultrasodm.core.geometry."""

import numpy as np
import pytest
import torch

from testkit.tinydata import C_TUSREC, random_tforms, tiny_S
from ultrasodm.core import geometry as g


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def translation(t):
    T = np.eye(4)
    T[:3, 3] = t
    return T


# --------------------------------------------------------------------------- point sets
def test_image_points_orders_and_values():
    H, W = 3, 4
    corners = g.image_points((H, W), "corners")
    np.testing.assert_array_equal(corners, [[1, 4, 1, 4], [1, 1, 3, 3], [0, 0, 0, 0], [1, 1, 1, 1]])
    np.testing.assert_array_equal(g.image_points((H, W), "centre")[:, 0], [2.5, 2.0, 0, 1])
    np.testing.assert_array_equal(g.image_points((H, W), "reference")[:2], [[2.5, 1, 4], [2, 1, 1]])
    pts = g.image_points((H, W), "all")
    assert pts.shape == (4, H * W)
    # row by row: y slow, x fast
    np.testing.assert_array_equal(pts[0, :5], [1, 2, 3, 4, 1])
    np.testing.assert_array_equal(pts[1, :5], [1, 1, 1, 1, 2])
    np.testing.assert_array_equal(pts[:2, -1], [W, H])
    with pytest.raises(ValueError):
        g.image_points((H, W), "edges")


# --------------------------------------------------------------------------- labels
def test_hand_built_pose_maps_points_where_they_must_go():
    """Frame 1 is frame 0 moved 3 mm along its own x axis and rotated 90 deg about its x axis."""
    S = tiny_S(24, 32)
    M = translation([3.0, 0.0, 0.0]) @ rot_x(np.pi / 2)  # T_{0<-1}, built by hand
    T0 = g.params_to_matrix(np.array([0.4, -0.2, 1.1, 50.0, -20.0, 300.0]))  # any camera pose
    T1 = T0 @ C_TUSREC @ M @ np.linalg.inv(C_TUSREC)
    tforms = np.stack([T0, T1])

    glob = g.global_transforms(tforms, C_TUSREC)
    np.testing.assert_allclose(glob[0], np.eye(4), atol=1e-12)
    # pixel (x, y) of frame 1 lies at S p in its own mm; rotating about x sends (X, Y, 0) to (X, 0, Y)
    p = g.image_points((24, 32), "corners")
    mm = S @ p
    expected = np.stack([mm[0] + 3.0, np.zeros(4), mm[1], np.ones(4)])
    np.testing.assert_allclose(g.transform_points(glob[1], mm), expected, atol=1e-9)
    # pixel (1, 1): S gives (0.229.. * 20, 0.2209.. * 20); hand-computed
    np.testing.assert_allclose(
        g.transform_points(glob[1], mm)[:3, 0], [0.229389190673828 * 20 + 3, 0, 0.220979690551758 * 20], atol=1e-9
    )
    np.testing.assert_allclose(g.local_transforms(tforms, C_TUSREC)[0], M, atol=1e-9)
    np.testing.assert_allclose(g.frame_to_frame(tforms, C_TUSREC, 1, 0), M, atol=1e-9)
    np.testing.assert_allclose(g.frame_to_frame(tforms, C_TUSREC, 0, 1), np.linalg.inv(M), atol=1e-9)


def test_labels_do_not_depend_on_the_camera():
    rng = np.random.default_rng(1)
    tforms = random_tforms(rng, 10)
    camera = g.params_to_matrix(np.array([1.0, 0.3, -0.5, 100, 200, -50]))
    np.testing.assert_allclose(
        g.global_transforms(camera @ tforms, C_TUSREC), g.global_transforms(tforms, C_TUSREC), atol=1e-9
    )


def test_chaining_local_gives_global_and_back():
    rng = np.random.default_rng(2)
    tforms = random_tforms(rng, 30)
    glob = g.global_transforms(tforms, C_TUSREC)
    local = g.local_transforms(tforms, C_TUSREC)
    assert glob.shape == (30, 4, 4) and local.shape == (29, 4, 4)
    np.testing.assert_allclose(g.chain_local(local), glob, atol=1e-9)
    np.testing.assert_allclose(g.global_to_local(glob), local, atol=1e-9)
    for i, j in [(5, 2), (2, 5), (29, 0)]:
        np.testing.assert_allclose(
            g.frame_to_frame(tforms, C_TUSREC, i, j), np.linalg.inv(glob[j]) @ glob[i], atol=1e-9
        )
    # the local step really is the previous frame's view: not the identity
    assert np.abs(local[0] - np.eye(4)).max() > 0.1


def test_torch_transforms_match_numpy_and_batch():
    rng = np.random.default_rng(3)
    tforms = random_tforms(rng, 12)
    local_np = g.local_transforms(tforms, C_TUSREC)
    local_t = g.local_transforms(torch.from_numpy(tforms), torch.from_numpy(C_TUSREC))
    assert isinstance(local_t, torch.Tensor)
    np.testing.assert_allclose(local_t.numpy(), local_np, atol=1e-9)
    batch = torch.stack([local_t, local_t.flip(0)])  # (B, N-1, 4, 4)
    chained = g.chain_local(batch)
    assert chained.shape == (2, 12, 4, 4)
    np.testing.assert_allclose(chained[0].numpy(), g.chain_local(local_np), atol=1e-9)
    np.testing.assert_allclose(g.global_to_local(chained).numpy(), batch.numpy(), atol=1e-9)


# --------------------------------------------------------------------------- 6-DoF
def test_params_convention_is_zyx():
    # R = Rz(a1) Ry(a2) Rx(a3): with a1 = a2 = 90 deg, x -> Ry x = -z -> Rz(-z) = -z; y -> Rz y = -x
    T = g.params_to_matrix(np.array([np.pi / 2, np.pi / 2, 0, 1, 2, 3]))
    np.testing.assert_allclose(T[:3, :3] @ [1, 0, 0], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3] @ [0, 1, 0], [-1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(g.params_to_matrix(np.array([0, 0, 0.5, 0, 0, 0])), rot_x(0.5), atol=1e-15)


def random_params(rng, n):
    ang = np.column_stack([rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.5, 1.5, n), rng.uniform(-np.pi, np.pi, n)])
    return np.column_stack([ang, rng.normal(0, 10, (n, 3))])


def test_params_round_trip_numpy_and_torch():
    rng = np.random.default_rng(4)
    params = random_params(rng, 200)
    T = g.params_to_matrix(params)
    assert T.shape == (200, 4, 4)
    np.testing.assert_allclose(
        np.swapaxes(T[:, :3, :3], 1, 2) @ T[:, :3, :3], np.broadcast_to(np.eye(3), (200, 3, 3)), atol=1e-12
    )
    np.testing.assert_allclose(g.matrix_to_params(T), params, atol=1e-10)
    Tt = g.params_to_matrix_torch(torch.from_numpy(params))
    np.testing.assert_allclose(Tt.numpy(), T, atol=1e-12)
    np.testing.assert_allclose(g.matrix_to_params_torch(Tt).numpy(), params, atol=1e-10)
    # matrix -> params -> matrix on real label matrices
    local = g.local_transforms(random_tforms(rng, 20), C_TUSREC)
    np.testing.assert_allclose(g.params_to_matrix(g.matrix_to_params(local)), local, atol=1e-9)


def test_gimbal_lock_round_trips_the_matrix():
    T = g.params_to_matrix(np.array([0.3, np.pi / 2, 0.2, 0, 0, 0]))
    np.testing.assert_allclose(g.params_to_matrix(g.matrix_to_params(T)), T, atol=1e-9)
    Tt = torch.from_numpy(T)
    np.testing.assert_allclose(g.params_to_matrix_torch(g.matrix_to_params_torch(Tt)).numpy(), T, atol=1e-9)


def test_torch_conversions_are_differentiable():
    rng = np.random.default_rng(5)
    params = torch.from_numpy(random_params(rng, 3)).requires_grad_(True)
    assert torch.autograd.gradcheck(g.params_to_matrix_torch, (params,))
    T = g.params_to_matrix_torch(params.detach()).requires_grad_(True)
    assert torch.autograd.gradcheck(g.matrix_to_params_torch, (T,))
    # gradient flows through chaining (what a drift loss needs)
    local = g.params_to_matrix_torch(params.unsqueeze(0))  # (1, 3, 4, 4)
    g.chain_local(local)[..., -1, :3, 3].sum().backward()
    assert params.grad is not None and torch.isfinite(params.grad).all() and params.grad.abs().sum() > 0


def test_orthonormalise_nearest_rotation():
    rng = np.random.default_rng(6)
    T = g.params_to_matrix(random_params(rng, 5))
    noisy = T.copy()
    noisy[:, :3, :3] += rng.normal(0, 1e-3, (5, 3, 3))
    noisy[:, 3, :3] = 1e-7
    fixed = g.orthonormalise(noisy)
    R = fixed[:, :3, :3]
    np.testing.assert_allclose(np.swapaxes(R, 1, 2) @ R, np.broadcast_to(np.eye(3), (5, 3, 3)), atol=1e-12)
    assert (np.linalg.det(R) > 0).all()
    np.testing.assert_allclose(fixed[:, :3, 3], T[:, :3, 3])
    np.testing.assert_array_equal(fixed[:, 3], np.broadcast_to([0, 0, 0, 1], (5, 4)))
    assert np.abs(R - T[:, :3, :3]).max() < 5e-3
    np.testing.assert_allclose(g.orthonormalise(torch.from_numpy(noisy)).numpy(), fixed, atol=1e-12)
