"""Components of ultrasodm.models: encoders, flow blend, patch embedding + 3-D PE, priors, head."""

import pytest
import torch
import torchvision

from ultrasodm.models.backbone import EfficientNetEncoder, ResNetEncoder, SmallCNN
from ultrasodm.models.embedding import (
    MotionPrior,
    PositionalEncoding3D,
    VideoPatchEmbedding,
    group_change,
)
from ultrasodm.models.flow import AttentionBlend, FlowEncoder
from ultrasodm.models.head import Regressor, TargetScaling


def n_params(m):
    return sum(p.numel() for p in m.parameters())


def test_efficientnet_b1_settings_are_torchvision_b1():
    # width 1.0 / depth 1.1 at stride 32 with an RGB stem is exactly torchvision's B1 trunk
    ours = EfficientNetEncoder(3, width_mult=1.0, depth_mult=1.1, out_stride=32)
    ref = torchvision.models.efficientnet_b1(weights=None).features
    assert n_params(ours) == n_params(ref)
    assert ours.out_channels == 1280


@pytest.mark.parametrize("stride,grid", [(8, (8, 10)), (16, (4, 5)), (32, (2, 3))])
def test_efficientnet_grayscale_stack_shapes(stride, grid):
    enc = EfficientNetEncoder(2, width_mult=0.1, depth_mult=0.1, out_stride=stride).eval()
    f = enc(torch.rand(3, 2, 64, 80))
    assert f.shape == (3, enc.out_channels, *grid)
    assert enc.features[0][0].in_channels == 2


def test_resnet_base64_is_torchvision_resnet18_trunk():
    ours = ResNetEncoder(3, base_width=64, out_stride=32)
    ref = torchvision.models.resnet18(weights=None)
    assert n_params(ours) == n_params(ref) - n_params(ref.fc)
    f = ResNetEncoder(2, base_width=4, out_stride=16).eval()(torch.rand(2, 2, 64, 80))
    assert f.shape == (2, 16, 4, 5)


def test_small_cnn_and_flow_encoder_reach_the_same_grid():
    cnn = SmallCNN(4, (4, 8, 8, 8)).eval()
    f = cnn(torch.rand(2, 4, 64, 80))
    assert f.shape == (2, 8, 4, 5) and cnn.out_stride == 16
    fe = FlowEncoder(out_channels=8, out_stride=16, widths=(4,)).eval()
    assert fe(torch.rand(2, 2, 60, 78), grid=(4, 5)).shape == (2, 8, 4, 5)  # resampled onto the grid


def test_attention_blend_is_a_convex_mix():
    blend = AttentionBlend(3)
    f_learned, f_flow = torch.full((1, 3, 2, 2), 5.0), torch.full((1, 3, 2, 2), -1.0)
    with torch.no_grad():
        blend.attention.weight.zero_()
        blend.attention.bias.fill_(50.0)  # alpha -> 1: the learned features
    assert torch.allclose(blend(f_learned, f_flow), f_learned)
    with torch.no_grad():
        blend.attention.bias.fill_(-50.0)  # alpha -> 0: the flow features
    assert torch.allclose(blend(f_learned, f_flow), f_flow)
    with torch.no_grad():
        blend.attention.bias.fill_(0.0)  # alpha = 0.5
    assert torch.allclose(blend(f_learned, f_flow), torch.full((1, 3, 2, 2), 2.0))


def test_patch_embedding_is_linear_of_patch_plus_pe():
    torch.manual_seed(0)
    emb = VideoPatchEmbedding(in_channels=3, dim=12, patch=2)
    f = torch.rand(2, 3, 3, 4, 6)  # (B, T', C, h', w')
    tokens, grid = emb(f)
    assert grid == (2, 3) and tokens.shape == (2, 3, 6, 12)
    # by hand: token (t, i, j) = W . vec(patch) + b + PE(t, i, j)
    b, t, i, j = 1, 2, 1, 2
    patch = f[b, t, :, 2 * i : 2 * i + 2, 2 * j : 2 * j + 2].reshape(-1)
    W = emb.linear.weight.reshape(12, -1)
    expected = W @ patch + emb.linear.bias + emb.pe(3, 2, 3)[t, i, j]
    assert torch.allclose(tokens[b, t, i * 3 + j], expected, atol=1e-5)


def test_positional_encoding_separates_time_and_space():
    pe = PositionalEncoding3D(30)(4, 3, 5)
    assert pe.shape == (4, 3, 5, 30)
    flat = pe.reshape(-1, 30)
    assert torch.cdist(flat, flat).add(torch.eye(60) * 1e3).min() > 1e-3  # every (t, i, j) distinct
    d_t = PositionalEncoding3D(30).dims[0]
    assert torch.equal(pe[1, 0, 0, d_t:], pe[2, 0, 0, d_t:])  # time only moves the time channels


def test_group_change_codes():
    g = torch.tensor([[0, 0, 1, 1, -1, 2]])
    assert group_change(g).tolist() == [[0, 1, 0, 2, 2]]


def test_motion_prior_uses_embedding_differences():
    prior = MotionPrior(embedding_dim=2, dim=4)
    e = torch.zeros(1, 3, 2)
    g = torch.zeros(1, 3, dtype=torch.long)
    same = prior(e, g)
    e2 = e.clone()
    e2[0, 2] = 1.0  # frame 2 moves in embedding space: only pair (1, 2) changes
    moved = prior(e2, g)
    assert torch.allclose(same[0, 0], moved[0, 0]) and not torch.allclose(same[0, 1], moved[0, 1])


def test_untrained_head_predicts_the_mean_and_scaling_applies():
    head, scaling = Regressor(8, 16, dropout=0.5), TargetScaling()
    scaling.set_stats([0.1, 0, 0, 0.5, 0, 0], [0.01, 1, 1, 0.2, 1, 1])
    out = scaling(head(torch.randn(2, 3, 8)))
    assert torch.allclose(out, torch.tensor([0.1, 0, 0, 0.5, 0, 0]).expand(2, 3, 6))
    assert torch.allclose(scaling(torch.ones(6)), torch.tensor([0.11, 1, 1, 0.7, 1, 1]))
