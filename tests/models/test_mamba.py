"""The selective SSM blocks: a real scan (parallel == sequential), causality of the Inner Mamba,
separate FPS / NPS encoders and the sigmoid gate of the Dual Mamba."""

import torch

from ultrasodm.models.mamba import BiMamba, DualMamba, InnerMamba, SelectiveSSM, selective_scan_backend, serialise


def test_cpu_uses_the_portable_scan():
    assert selective_scan_backend(torch.zeros(1)) == "mambapy"


def test_parallel_scan_equals_sequential_recurrence():
    torch.manual_seed(0)
    ssm = SelectiveSSM(dim=8, n_layers=2, d_state=4, expand=2)
    x = torch.randn(3, 11, 8)
    y_parallel = ssm(x)
    ssm.config.pscan = False  # mambapy's step-by-step recurrence h_t = A_t h_{t-1} + B_t x_t
    y_sequential = ssm(x)
    assert torch.allclose(y_parallel, y_sequential, atol=1e-5)


def test_inner_mamba_is_causal_and_mixes_time():
    torch.manual_seed(0)
    inner = InnerMamba(dim=8, n_layers=2, d_state=4, expand=2)
    x = torch.randn(2, 7, 5, 8)  # (B, T', N, D)
    t = 3
    x2 = x.clone()
    x2[:, t] += 1.0  # perturb frame (pair) t
    y, y2 = inner(x), inner(x2)
    assert torch.equal(y[:, :t], y2[:, :t])  # the past does not see the future
    after = (y2[:, t + 1 :] - y[:, t + 1 :]).abs().amax(dim=(0, 2, 3))
    assert (after > 1e-4).all()  # every later step is changed: real temporal mixing
    # tokens are independent sequences: perturbing one position leaves the others alone
    x3 = x.clone()
    x3[:, t, 0] += 1.0
    assert torch.equal(inner(x3)[:, :, 1:], y[:, :, 1:])


def test_bidirectional_mamba_sees_both_directions():
    torch.manual_seed(0)
    bi = BiMamba(dim=8, n_layers=1, d_state=4, expand=2)
    x = torch.randn(1, 9, 8)
    x2 = x.clone()
    x2[:, -1] += 1.0
    # the first output sees the last input (only through the backward scan: the forward one is causal)
    assert (bi(x2)[:, 0] - bi(x)[:, 0]).abs().max() > 1e-6
    assert torch.equal(bi.forward_ssm(x2)[:, :-1], bi.forward_ssm(x)[:, :-1])


def test_serialise_orders_tokens_pair_by_pair():
    tokens = torch.arange(2 * 3 * 1, dtype=torch.float32).reshape(1, 2, 3, 1)  # (B, T', N, D)
    order = torch.tensor([[[2, 0], [1, 2]]])
    assert serialise(tokens, order).flatten().tolist() == [2.0, 0.0, 4.0, 5.0]


def test_dual_mamba_separate_encoders_and_gate():
    torch.manual_seed(0)
    dual = DualMamba(dim=8, streams=("fps", "nps"), n_layers=1, d_state=4, expand=2)
    fps_ids = {id(p) for p in dual.mamba_fps.parameters()}
    assert not fps_ids & {id(p) for p in dual.mamba_nps.parameters()}
    y = torch.randn(2, 3, 6, 8)
    orders = {"fps": torch.tensor([0, 5, 2]).expand(2, 3, 3), "nps": torch.tensor([1, 2, 3]).expand(2, 3, 3)}
    with torch.no_grad():
        dual.gate.weight.zero_()
        dual.gate.bias.fill_(50.0)  # sigma -> 1: O_dual = O_F
        out = dual(y, orders)
        assert torch.allclose(out["O_dual"], out["O_F"], atol=1e-6)
        dual.gate.bias.fill_(-50.0)  # sigma -> 0: O_dual = O_N
        out = dual(y, orders)
        assert torch.allclose(out["O_dual"], out["O_N"], atol=1e-6)
        # the ordering matters: the scan is not permutation invariant
        other = dict(orders, fps=torch.tensor([2, 5, 0]).expand(2, 3, 3))
        assert not torch.allclose(dual(y, other)["O_F"].sum(1), out["O_F"].sum(1))
    single = DualMamba(dim=8, streams=("nps",), n_layers=1, d_state=4, expand=2)
    assert single.mamba_fps is None and single.gate is None
    o = single(y, orders)
    assert torch.equal(o["O_dual"], o["O_N"]) and "O_F" not in o
