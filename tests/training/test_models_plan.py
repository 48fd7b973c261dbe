"""What the models rules read from the config (ultrasodm.training.plan): each variant's inputs."""

from types import SimpleNamespace

from testkit.config import load_config
from ultrasodm.models.variants import variant_seeds
from ultrasodm.training.plan import ModelsPlan, evaluate_key, predict_window


def wc(**kw):
    return SimpleNamespace(**kw)


def test_train_and_evaluate_inputs_follow_the_variants_needs():
    cfg = load_config()
    plan = ModelsPlan(cfg, "MARKER")
    assert plan.train_inputs(wc(variant="linear", seed="0")) == {
        "train_cache": "results/cache/train.h5",
        "val_cache": "results/cache/val.h5",
        "tracking": "MARKER",
    }
    full = plan.evaluate_inputs(wc(variant="ultrasodm"))
    assert full["tracking"] == "MARKER"
    assert [full[f"model_seed{s}"] for s in cfg["seeds"]] == [
        f"results/models/ultrasodm/seed{s}/model.pt" for s in cfg["seeds"]
    ]
    for split in ("val", "test"):
        assert {f"{split}_{k}" for k in ("cache", "flow", "embedding", "group")} <= set(full)
    assert set(plan.evaluate_inputs(wc(variant="cnn_of"))) == {
        *(f"model_seed{s}" for s in variant_seeds(cfg, "cnn_of")),  # its own three seeds
        "tracking",
        "val_cache",
        "val_flow",
        "test_cache",
        "test_flow",
    }


def test_evaluate_outputs_keep_the_per_seed_and_split_paths():
    """One evaluate_model job per variant writes every seed's files at the per-(variant, seed)
    paths that the downstream rules (hitl, apply, report) ask for."""
    out = ModelsPlan.evaluate_outputs([3, 5])
    assert out["seed3_val_predictions"] == "results/predictions/{variant}/seed3/val.h5"
    assert out["seed5_test_table"] == "results/metrics/{variant}/seed5/test_per_scan.csv"
    assert out["seed5_test_summary"] == "results/metrics/{variant}/seed5/test_summary.json"
    assert out[evaluate_key(3, "test", "predictions")] == "results/predictions/{variant}/seed3/test.h5"
    assert len(out) == len(set(out.values())) == 3 * len(ModelsPlan.splits) * 2
    assert all("{seed}" not in p and "{split}" not in p for p in out.values())


def test_params_are_what_a_model_depends_on():
    cfg = load_config()
    plan = ModelsPlan(cfg, "m")
    weighted = [v for v, e in cfg["variants"].items() if e.get("uncertainty_weighting")]
    plain = [v for v in cfg["variants"] if v not in weighted]
    assert weighted and plain
    values = plan.train_config(wc(variant=plain[0]))["values"]
    # how the model is predicted is not what it learns, but for the window its file records
    assert values["training"]["predict"] == {"window": cfg["training"]["predict"]["window"]}
    assert values["training"]["epochs"] == cfg["training"]["epochs"]
    assert "uncertainty" not in values  # the weighting is the weighted variants' only
    assert plan.train_config(wc(variant=weighted[0]))["values"]["uncertainty"] == {
        "weighting": cfg["uncertainty"]["weighting"]
    }
    entry = values["variants"][plain[0]]
    assert list(values["variants"]) == [plain[0]]  # no other variant's entry
    assert "label" not in entry and entry["model"] == cfg["variants"][plain[0]]["model"]  # no display keys
    assert "seeds" not in entry and "parent" not in plan.train_config(wc(variant="flow"))["values"]["variants"]["flow"]
    assert plan.window(wc(variant="flow")) == cfg["training"]["curriculum"]["end"]  # predict.window null by default
    assert plan.window(wc(variant="flow_mamba_long")) == "scan"  # its own whole-scan window
    assert predict_window(cfg) == cfg["training"]["curriculum"]["end"]


def test_one_evaluate_rule_per_seed_list():
    """A rule's outputs cannot depend on its wildcards: the variants with the top-level seeds are
    evaluate_model, those with their own list another rule; every variant is in exactly one."""
    cfg = load_config()
    groups = ModelsPlan(cfg, "m").seed_groups()
    names = [n for n, _, _ in groups]
    assert "evaluate_model" in names and len(set(names)) == len(names)
    for name, seeds, variants in groups:
        assert all(variant_seeds(cfg, v) == seeds for v in variants)
        assert name == "evaluate_model" or name == "evaluate_model_seeds_" + "_".join(map(str, seeds))
    assert sorted(v for _, _, vs in groups for v in vs) == sorted(cfg["variants"])
    assert dict((n, s) for n, s, _ in groups)["evaluate_model"] == cfg["seeds"] == [0, 1, 2, 3, 4]
