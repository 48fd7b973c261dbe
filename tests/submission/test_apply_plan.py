"""What the apply rules read from the config (ultrasodm.submission.plan)."""

from types import SimpleNamespace

from testkit.config import load_config
from ultrasodm.submission.plan import ApplyPlan


def test_apply_inputs_follow_the_variant_and_the_uncertainty_layer():
    cfg = load_config()
    plan = ApplyPlan(cfg, ["0", "1"], "results/data/synthetic", "MARKER")
    full = plan.inputs(SimpleNamespace(variant="ultrasodm"))
    assert full["summaries"] == [f"results/metrics/ultrasodm/seed{s}/val_summary.json" for s in "01"]
    assert full["models"] == [f"results/models/ultrasodm/seed{s}/model.pt" for s in "01"]
    # the gate's chosen estimator's thresholds, MC dropout's as the fallback, and the acquisition classifier
    assert full["calibrations"] == [f"results/uncertainty/ultrasodm/seed{s}/thresholds.json" for s in "01"]
    assert full["mc_calibrations"] == [
        f"results/uncertainty/ultrasodm/seed{s}/thresholds_mc_dropout.json" for s in "01"
    ]
    assert full["acquisition"] == "results/uncertainty/ultrasodm/acquisition.json"
    real = ApplyPlan(load_config({"data": {"source": "tusrec"}}), ["0"], "root", "m")
    assert "acquisition" not in real.inputs(SimpleNamespace(variant="ultrasodm"))  # no events: no classifier
    assert full["encoder"] == "results/contrastive/encoder.pt" and full["tracking"] == "MARKER"
    plain = plan.inputs(SimpleNamespace(variant="flow"))
    assert "encoder" not in plain and "calibrations" not in plain and "acquisition" not in plain
    off = ApplyPlan(load_config({"apply": {"uncertainty": False}}), ["0"], "root", "m")
    assert "calibrations" not in off.inputs(SimpleNamespace(variant="ultrasodm"))


def test_apply_outputs_one_job_per_variant_on_the_configured_split():
    plan = ApplyPlan(load_config({"apply": {"split": "val"}}), ["0"], "root", "m")
    out = plan.outputs()
    assert out["best"] == "results/apply/{variant}/best_seed.json"
    assert out["scores"] == "results/apply/{variant}/val/scores.json" and "export" not in out
    kept = ApplyPlan(load_config({"apply": {"keep_exports": True}}), ["0"], "root", "m")
    assert kept.outputs(lambda p: ("dir", p))["export"] == ("dir", "results/apply/{variant}/test/export")
    assert plan.final_outputs(["a"]) == [
        f"results/apply/a/val/{n}" for n in ("summary.csv", "scores.csv", "scores.json")
    ]
