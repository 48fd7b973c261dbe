"""What the performance rules read from the config (ultrasodm.bench.plan)."""

from types import SimpleNamespace

from testkit.config import load_config
from ultrasodm.bench.plan import (
    benchmark_patterns,
    runtime_inputs,
    scaling_settings,
    streaming_inputs,
    streaming_settings,
    streaming_variants,
)
from ultrasodm.bench.scaling import ScalingSettings
from ultrasodm.bench.streaming import StreamingSettings
from ultrasodm.models.variants import full_variant, variant_order


def test_scaling_uses_the_full_models_mamba_size():
    cfg = load_config(
        {"training": {"architecture": {"dim": 48, "heads": 6, "mamba": {"n_layers": 3, "d_state": 4, "expand": 1}}}}
    )
    full = full_variant(cfg)
    assert cfg["variants"][full]["role"] == "full"
    s = ScalingSettings.from_dict(scaling_settings(cfg))  # default: the variant with role full
    assert (s.d_model, s.n_layers, s.d_state, s.expand_factor, s.n_heads) == (48, 3, 4, 1, 6)
    assert scaling_settings(cfg) == scaling_settings(cfg, full)
    assert s.lengths[0] == 64 and s.lengths[-1] == 4096
    # without that variant: the defaults
    assert ScalingSettings.from_dict(scaling_settings(cfg, "not_configured")).d_model == ScalingSettings().d_model


def test_streaming_inputs_follow_the_variants_needs():
    cfg = load_config()
    name = full_variant(cfg)  # the full model: priors, flow, and the uncertainty stage
    full = streaming_inputs(cfg, name, "0")
    assert full == {
        "model": f"results/models/{name}/seed0/model.pt",
        "cache": "results/cache/test.h5",
        "flow": "results/flow/test.h5",
        "embedding": "results/embeddings/test.h5",
        "group": "results/groups/test.h5",
        "encoder": "results/contrastive/encoder.pt",
        "thresholds": f"results/uncertainty/{name}/seed0/thresholds_mc_dropout.json",
    }
    assert set(streaming_inputs(cfg, "flow_mamba", "1")) == {"model", "cache", "flow"}
    settings = StreamingSettings.from_dict(streaming_settings(cfg))
    streamed = [v for v in cfg["variants"] if "streaming" in cfg["variants"][v]["stages"]]
    assert streaming_variants(cfg) == streamed == [name]
    more = load_config({"variants": {"flow": {"stages": ["streaming"]}}})
    assert streaming_variants(more) == [v for v in variant_order(more) if v in ("flow", name)]
    assert settings.k == cfg["uncertainty"]["k"] and settings.window == cfg["training"]["curriculum"]["end"]


def test_runtime_inputs_and_benchmark_patterns():
    finals = [
        "results/metrics/a.csv",
        "reports/figures/x.png",
        "benchmarks/performance/runtime.json",
        "benchmarks/performance/streaming_ultrasodm.json",
    ]
    assert runtime_inputs(finals, ["benchmarks/performance/runtime.json", "reports/tables/runtime.csv"]) == [
        "results/metrics/a.csv",
        "reports/figures/x.png",
        "benchmarks/performance/streaming_ultrasodm.json",
    ]
    rules = [
        SimpleNamespace(name="train_model", benchmark="benchmarks/models/{variant}/seed{seed}/train.tsv"),
        SimpleNamespace(name="split_subjects", benchmark=None),
    ]
    assert benchmark_patterns(rules) == {"train_model": "benchmarks/models/{variant}/seed{seed}/train.tsv"}


def test_bench_plan_puts_the_machine_speed_before_the_runtime_table():
    from ultrasodm.bench.plan import MACHINE_SPEED, BenchPlan

    cfg = load_config()
    rules = [SimpleNamespace(name="a", benchmark="benchmarks/a.tsv"), SimpleNamespace(name="b", benchmark=None)]
    plan = BenchPlan(
        cfg,
        ["3"],
        lambda: ["x", "reports/tables/runtime.md"],
        ["reports/tables/runtime.md"],
        SimpleNamespace(rules=rules),
    )
    assert plan.runtime_inputs(None) == {"speed": MACHINE_SPEED, "finals": ["x"]}
    assert plan.benchmark_patterns(None) == {"a": "benchmarks/a.tsv"}
    assert (
        plan.streaming_inputs(SimpleNamespace(variant="ultrasodm"))["model"]
        == "results/models/ultrasodm/seed3/model.pt"
    )


def test_estimator_benchmark_reads_every_seed_of_the_variant():
    """The seed ensemble is timed over all trained seeds; the priors' files only where the variant has them."""
    from ultrasodm.bench.plan import BenchPlan

    cfg = load_config()
    plan = BenchPlan(cfg, ["0", "1", "2"], list, [], SimpleNamespace(rules=[]))
    full = plan.estimator_inputs(SimpleNamespace(variant="ultrasodm"))
    assert full["models"] == [f"results/models/ultrasodm/seed{s}/model.pt" for s in "012"]
    assert full["embedding"] == "results/embeddings/test.h5" and full["cache"] == "results/cache/test.h5"
    assert "embedding" not in plan.estimator_inputs(SimpleNamespace(variant="flow"))
