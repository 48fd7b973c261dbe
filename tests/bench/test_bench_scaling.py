"""Sequence-scaling benchmark: the measuring tools and the fit, on tiny sizes (a few seconds)."""

import json

import numpy as np
import pandas as pd
import pytest
import torch

from ultrasodm.bench.measure import peak_memory_bytes, time_call
from ultrasodm.bench.scaling import (
    ScalingSettings,
    build_mamba,
    build_transformer,
    fit_power_law,
    mamba_initial_caches,
    measure_one,
    plot_scaling,
    run_scaling,
    write_scaling,
)


def test_fit_power_law_recovers_exponent_and_coefficient():
    lengths = np.array([64, 128, 256, 512, 1024])
    k, c = fit_power_law(lengths, 3.0 * lengths**1.5)
    assert k == pytest.approx(1.5, abs=1e-9)
    assert c == pytest.approx(3.0, rel=1e-9)


def test_fit_power_law_needs_two_positive_points():
    with pytest.raises(ValueError):
        fit_power_law([64], [1.0])
    with pytest.raises(ValueError):
        fit_power_law([64, 128], [1.0, 0.0])


def test_peak_memory_counts_a_tensor_held_during_the_call():
    n = 1 << 20  # 1 Mi float32 = 4 MiB

    def hold_two():
        a = torch.ones(n)
        b = torch.ones(n)  # both alive: peak >= 8 MiB
        return float((a + b).sum())  # the sum's temporary adds another 4 MiB

    peak = peak_memory_bytes(hold_two)
    assert 12 * 2**20 <= peak < 13 * 2**20


def test_time_call_runs_warmup_and_repeats():
    calls = []
    timing = time_call(lambda: calls.append(1), repeats=4, warmup=2)
    assert len(calls) == 6
    assert timing.repeats == 4 and 0 <= timing.min_s <= timing.median_s


def test_mamba_recurrent_step_matches_parallel_forward():
    # The streaming form must compute what the window form computes (same causal model).
    torch.manual_seed(0)
    settings = ScalingSettings(d_model=8, n_layers=2, d_state=4)
    ssm = build_mamba(settings).eval()
    x = torch.randn(2, 12, 8)  # (B, L, D)
    with torch.no_grad():
        parallel = ssm(x)
        caches = mamba_initial_caches(ssm, batch=2)
        steps = []
        for t in range(x.shape[1]):
            y, caches = ssm.mamba.step(x[:, t], caches)
            steps.append(y)
    torch.testing.assert_close(torch.stack(steps, dim=1), parallel, rtol=1e-4, atol=1e-5)


def test_run_scaling_tiny_writes_rows_fits_and_figure(tmp_path):
    settings = ScalingSettings(
        lengths=(16, 32, 64),
        d_model=8,
        n_layers=1,
        d_state=4,
        n_heads=2,
        repeats=1,
        warmup=0,
        min_total_s=0.0,
        fit_min_length=32,
    )
    result = run_scaling(settings, log=lambda line: None)
    curves = {(r["module"], r["mode"]) for r in result.rows}
    assert curves == {
        ("mamba", "forward"),
        ("mamba", "forward_backward"),
        ("mamba", "step"),
        ("transformer", "forward"),
        ("transformer", "forward_backward"),
    }
    assert len(result.rows) == 5 * 3
    mem = {r["length"]: r["peak_mb"] for r in result.rows if (r["module"], r["mode"]) == ("mamba", "forward")}
    # the selective scan holds (L, E*D, N) tensors: memory doubles with the length
    assert 1.6 < mem[64] / mem[32] < 2.4
    step_mem = [r["peak_mb"] for r in result.rows if r["mode"] == "step"]
    assert max(step_mem) == pytest.approx(min(step_mem), rel=0.05)  # constant-size recurrent state
    for fit in result.fits:
        assert "exponent_seconds_all" in fit and "exponent_peak_mb_long" in fit

    paths = {k: tmp_path / f"s.{k}" for k in ("json", "csv", "png", "pdf")}
    write_scaling(result, paths["json"], paths["csv"])
    plot_scaling(result, paths["png"], paths["pdf"])
    data = json.loads(paths["json"].read_text())
    assert data["settings"]["lengths"] == [16, 32, 64]
    assert len(pd.read_csv(paths["csv"])) == 15
    assert paths["png"].stat().st_size > 10_000 and paths["pdf"].stat().st_size > 5_000


def test_settings_from_dict_rejects_unknown_keys():
    assert ScalingSettings.from_dict({"lengths": [8, 16]}).lengths == (8, 16)
    with pytest.raises(ValueError, match="widht"):
        ScalingSettings.from_dict({"widht": 3})


def test_time_call_adds_repeats_until_the_minimum_total():
    import time

    calls = []

    def sleepy():
        calls.append(1)
        time.sleep(0.01)

    timing = time_call(sleepy, repeats=2, warmup=0, min_total_s=0.05, max_repeats=20)
    assert 5 <= timing.repeats <= 8 and len(calls) == timing.repeats
    assert time_call(sleepy, repeats=2, warmup=0, min_total_s=10.0, max_repeats=3).repeats == 3


def test_transformer_is_measured_without_materialising_attention():
    """The fused inference fast path would hold the L x L weights (4 heads x 512^2 x 4 B = 4 MB);
    through scaled-dot-product attention one forward needs well under 1 MB at this width. The
    user's fast-path setting is restored afterwards."""
    settings = ScalingSettings(lengths=(512,), d_model=16, n_layers=1, n_heads=4, repeats=1, warmup=1, min_total_s=0.0)
    before = torch.backends.mha.get_fastpath_enabled()
    row = measure_one(build_transformer(settings), "transformer", "forward", 512, settings)
    assert row["peak_mb"] < 1.0
    assert torch.backends.mha.get_fastpath_enabled() == before
