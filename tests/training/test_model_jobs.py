"""The rule-level jobs: training and evaluation runs reach MLflow with their per-epoch metrics."""

import pytest

from testkit.config import tiny_config
from testkit.models import write_tiny_split


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    d = tmp_path_factory.mktemp("jobs")
    files = {s: write_tiny_split(d, s, n_scans=2, n_frames=8, seed=i) for i, s in enumerate(("train", "val"))}
    cfg = tiny_config(epochs=2, steps_per_epoch=1)
    cfg["tracking"] = {
        "uri": f"sqlite:///{d}/mlflow.db",
        "artifact_root": str(d / "artifacts"),
        "experiment": "test-models",
    }
    from ultrasodm.core.tracking import init_tracking

    init_tracking(cfg["tracking"])
    return d, files, cfg


@pytest.mark.slow
def test_training_and_evaluation_runs_are_logged(tracked):
    from mlflow import MlflowClient

    from ultrasodm.metrics.evaluation import evaluate_predictions_job
    from ultrasodm.predict.window import predict_scans
    from ultrasodm.training.data import SplitFiles
    from ultrasodm.training.jobs import train_model_job

    d, files, cfg = tracked
    inputs = {f"{s}_{k}": files[s][k] for s in files for k in ("cache", "flow")}
    stats = train_model_job(cfg, "flow", 1, inputs, d / "m/model.pt", d / "m/stats.json")
    assert stats["train_steps"] == 2
    v = files["val"]
    predict_scans(d / "m/model.pt", SplitFiles(v["cache"], v["flow"]), d / "m/val.h5", stride=2)
    summary = evaluate_predictions_job(
        cfg, "flow", 1, d / "m/val.h5", v["cache"], d / "m/t.csv", d / "m/s.json", split="val"
    )
    client = MlflowClient(tracking_uri=cfg["tracking"]["uri"])
    exp = client.get_experiment_by_name("test-models")
    runs = {r.info.run_name: r for r in client.search_runs([exp.experiment_id])}
    train, ev = runs["train flow seed1"], runs["evaluate flow seed1 val"]
    assert train.data.tags["variant"] == "flow" and train.data.tags["seed"] == "1"
    assert [m.step for m in client.get_metric_history(train.info.run_id, "val_total")] == [1, 2]
    assert ev.data.tags["rule"] == "evaluate_predictions"
    assert ev.data.metrics["val_DE"] == pytest.approx(summary["metrics"]["DE"]["mean"])
