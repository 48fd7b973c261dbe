"""What the HITL rules read from the config (ultrasodm.hitl.plan)."""

from types import SimpleNamespace

from testkit.config import load_config
from ultrasodm.hitl.plan import HitlPlan


def _first_hitl_variant(cfg):
    return next(v for v, e in cfg["variants"].items() if "uncertainty" in (e.get("stages") or []))


def test_hitl_inputs_and_the_example_run():
    cfg = load_config()
    v = _first_hitl_variant(cfg)  # a variant with the contrastive priors in the default config
    plan = HitlPlan(cfg, ["0", "1"], "results/data/synthetic", "MARKER")
    assert plan.variants[0] == v and plan.synthetic
    assert plan.example_run == (v, "0")
    inp = plan.predict_inputs(SimpleNamespace(variant=v, seed="1"))
    assert inp["model"] == f"results/models/{v}/seed1/model.pt"
    assert {"val_cache", "val_embedding", "test_flow", "test_group"} <= set(inp)
    assert HitlPlan.predict_outputs()["val_pred"] == "results/uncertainty/{variant}/seed{seed}/val.h5"
    # one calibration job per variant reads every seed's predictions (the seed ensemble)
    cal = plan.calibrate_inputs(SimpleNamespace(variant=v))
    assert cal["val_preds"] == [f"results/uncertainty/{v}/seed{s}/val.h5" for s in "01"]
    assert cal["test_cache"] == "results/cache/test.h5" and cal["tracking"] == "MARKER"
    out = plan.calibrate_outputs()
    assert out["estimators"] == "results/uncertainty/{variant}/estimators.json"
    assert out["test_gates"] == [f"results/uncertainty/{{variant}}/seed{s}/gate_test.h5" for s in "01"]
    assert out["mc_thresholds"][1] == "results/uncertainty/{variant}/seed1/thresholds_mc_dropout.json"
    # synthetic data with the acquisition estimator a candidate: its classifier is an output
    assert out["acquisition"] == "results/uncertainty/{variant}/acquisition.json"
    assert plan.per_variant("{variant}.json") == [f"{x}.json" for x in plan.variants]
    sal = plan.saliency_inputs()
    assert sal["frames"] == f"results/hitl/prompts/{v}/seed0/test_frames.csv"
    assert plan.safety_loop_inputs()["thresholds"] == f"results/uncertainty/{v}/seed0/thresholds.json"
    re = plan.reacquire_inputs(SimpleNamespace(variant=v, seed="1"))
    assert re["encoder"] == "results/contrastive/encoder.pt" and re["root"] == "results/data/synthetic"
    assert re["frames"] == f"results/uncertainty/{v}/seed1/test_frames.csv"  # the gate's levels
    assert re["classifier"] == f"results/uncertainty/{v}/acquisition.json"  # re-scores re-rendered scans
    assert plan.runs("{variant}/{seed}")[:2] == [f"{v}/0", f"{v}/1"]


def test_real_data_draw_the_calibration_levels_and_no_variant_means_no_inputs():
    real_cfg = load_config({"data": {"source": "tusrec"}})
    v = _first_hitl_variant(real_cfg)
    real = HitlPlan(real_cfg, ["0"], "root", "m")
    assert "acquisition" not in real.calibrate_outputs()  # no events: no classifier
    assert real.saliency_inputs()["frames"] == f"results/uncertainty/{v}/seed0/test_frames.csv"
    cfg = load_config()
    none_cfg = dict(cfg, variants={n: {**e, "stages": []} for n, e in cfg["variants"].items()})
    none = HitlPlan(none_cfg, ["0"], "root", "m")
    assert none.example_run is None and none.saliency_inputs() == {} and none.safety_loop_inputs() == {}


def test_learned_prompts_read_the_acquisition_file_and_need_its_estimator():
    import pytest

    from ultrasodm.core.errors import ConfigError

    cfg = load_config()
    v = _first_hitl_variant(cfg)
    assert cfg["hitl"]["prompts"]["generator"] == "learned"
    inp = HitlPlan(cfg, ["0"], "root", "m").prompt_inputs(SimpleNamespace(variant=v, seed="0"))
    assert inp["classifier"] == f"results/uncertainty/{v}/acquisition.json"
    assert inp["test_pred"] == f"results/uncertainty/{v}/seed0/gate_test.h5" and inp["tracking"] == "m"
    rules = load_config({"hitl": {"prompts": {"generator": "rules"}}})
    assert "classifier" not in HitlPlan(rules, ["0"], "root", "m").prompt_inputs(SimpleNamespace(variant=v, seed="0"))
    no_acquisition = load_config({"uncertainty": {"estimators": {"candidates": ["mc_dropout", "ensemble"]}}})
    with pytest.raises(ConfigError, match="hitl.prompts.generator: 'learned' needs the acquisition estimator"):
        HitlPlan(no_acquisition, ["0"], "root", "m")
    HitlPlan(load_config({"data": {"source": "tusrec"}}), ["0"], "root", "m")  # no prompts on real data: no error
