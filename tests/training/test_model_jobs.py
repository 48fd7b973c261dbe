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


def _flow_variant_without_priors(cfg) -> str:
    """A configured network variant that reads the flow but not the contrastive priors."""
    from ultrasodm.models.variants import needs_flow, needs_priors, variant_spec

    return next(
        n
        for n in cfg["variants"]
        if cfg["variants"][n]["model"] == "network"
        and needs_flow(variant_spec(cfg, n))
        and not needs_priors(variant_spec(cfg, n))
    )


@pytest.mark.slow
def test_one_model_run_holds_training_evaluation_and_artifacts(tracked):
    from mlflow import MlflowClient

    from ultrasodm.metrics.evaluation import evaluate_predictions_job
    from ultrasodm.predict.window import predict_scans
    from ultrasodm.training.data import SplitFiles
    from ultrasodm.training.jobs import train_model_job

    d, files, cfg = tracked
    name = _flow_variant_without_priors(cfg)
    inputs = {f"{s}_{k}": files[s][k] for s in files for k in ("cache", "flow")}
    stats = train_model_job(cfg, name, 1, inputs, d / "m/model.pt", d / "m/stats.json")
    assert stats["train_steps"] == 2
    v = files["val"]
    predict_scans(d / "m/model.pt", SplitFiles(v["cache"], v["flow"]), d / "m/val.h5", stride=2)
    summaries = {
        split: evaluate_predictions_job(
            cfg, name, 1, d / "m/val.h5", v["cache"], d / f"m/{split}_t.csv", d / f"m/{split}_s.json", split=split
        )
        for split in ("val", "test")  # the validation file scored as both splits: two evaluations, one run
    }
    client = MlflowClient(tracking_uri=cfg["tracking"]["uri"])
    exp = client.get_experiment_by_name("test-models")
    runs = client.search_runs([exp.experiment_id])
    assert [r.info.run_name for r in runs] == [f"{name} seed1"]  # no separate evaluation runs
    run = runs[0]
    tags = run.data.tags
    assert (tags["variant"], tags["seed"], tags["stage"], tags["rule"]) == (name, "1", "models", "train_model")
    assert tags["label"] == cfg["variants"][name]["label"] and tags["role"] == cfg["variants"][name]["role"]
    assert run.info.status == "FINISHED"
    assert [m.step for m in client.get_metric_history(run.info.run_id, "val_total")] == [1, 2]
    for split, summary in summaries.items():
        assert run.data.metrics[f"{split}_DE"] == pytest.approx(summary["metrics"]["DE"]["mean"])
        assert run.data.metrics[f"{split}_final_score"] == pytest.approx(summary["metrics"]["final_score"]["mean"])

    def listed(path=None):
        return {a.path for a in client.list_artifacts(run.info.run_id, path)}

    assert listed() == {"model", "metrics", "figures", "stats.json"}
    assert listed("model") == {"model/model.pt"}
    assert listed("metrics/test") == {"metrics/test/test_t.csv", "metrics/test/test_s.json"}
    assert listed("figures") == {"figures/trajectories_test.png"}  # the test split's figure only


@pytest.mark.slow
def test_evaluate_model_job_predicts_and_scores_every_split(tracked, capsys):
    """The evaluate_model job: per split, the same files as predict_scans then evaluate_predictions
    run one by one, each a named step of the log; the scores reach the model's MLflow run."""
    import pandas as pd
    from mlflow import MlflowClient

    from ultrasodm.metrics.evaluation import evaluate_predictions
    from ultrasodm.metrics.jobs import SplitOutputs, evaluate_model_job
    from ultrasodm.predict.window import predict_scans
    from ultrasodm.training.data import SplitFiles
    from ultrasodm.training.jobs import train_model_job

    d, files, cfg = tracked
    name = _flow_variant_without_priors(cfg)
    inputs = {f"{s}_{k}": files[s][k] for s in files for k in ("cache", "flow")}
    train_model_job(cfg, name, 2, inputs, d / "e/model.pt", d / "e/stats.json")
    split_files = {s: SplitFiles(files[s]["cache"], files[s]["flow"]) for s in ("val", "train")}
    outs = {s: SplitOutputs(d / f"e/{s}.h5", d / f"e/{s}.csv", d / f"e/{s}.json") for s in split_files}
    capsys.readouterr()
    summaries = evaluate_model_job(cfg, name, 2, d / "e/model.pt", split_files, outs, window=4, stride=2, batch_size=4)
    log = capsys.readouterr().err
    for s in ("val", "train"):
        assert f"step predict_scans {s}: " in log and f"step evaluate_predictions {s}: " in log
        predict_scans(d / "e/model.pt", split_files[s], d / f"e/{s}_alone.h5", window=4, stride=2, batch_size=4)
        alone = evaluate_predictions(d / f"e/{s}_alone.h5", files[s]["cache"], d / f"e/{s}_a.csv", d / f"e/{s}_a.json")
        pd.testing.assert_frame_equal(pd.read_csv(outs[s].table), pd.read_csv(d / f"e/{s}_a.csv"))
        assert summaries[s]["metrics"]["DE"]["mean"] == pytest.approx(alone["metrics"]["DE"]["mean"])
        assert summaries[s]["split"] == s
    client = MlflowClient(tracking_uri=cfg["tracking"]["uri"])
    exp = client.get_experiment_by_name("test-models")
    run = next(r for r in client.search_runs([exp.experiment_id]) if r.info.run_name == f"{name} seed2")
    for s in ("val", "train"):
        assert run.data.metrics[f"{s}_DE"] == pytest.approx(summaries[s]["metrics"]["DE"]["mean"])


@pytest.mark.slow
def test_evaluate_variant_job_writes_what_per_seed_jobs_write(tracked, capsys):
    """The evaluate_model job of one variant: for every seed, the same prediction file, per-scan
    table and summary as that seed's job run on its own, each step named with its seed in the log,
    and each seed's scores in that seed's MLflow run."""
    import json

    import h5py
    import numpy as np
    import pandas as pd
    from mlflow import MlflowClient

    from ultrasodm.metrics.jobs import SplitOutputs, evaluate_model_job, evaluate_variant_job
    from ultrasodm.training.data import SplitFiles
    from ultrasodm.training.jobs import train_model_job

    d, files, cfg = tracked
    name = next(n for n in cfg["variants"] if cfg["variants"][n]["model"] == "network")
    inputs = {f"{s}_{k}": path for s in files for k, path in files[s].items()}
    seeds = (3, 4)
    models = {}
    for seed in seeds:
        models[seed] = d / f"v/seed{seed}/model.pt"
        train_model_job(cfg, name, seed, inputs, models[seed], d / f"v/seed{seed}/stats.json")
    split_files = {s: SplitFiles(*(files[s][k] for k in ("cache", "flow", "embedding", "group"))) for s in files}

    def outputs(root, seed):
        return {s: SplitOutputs(*(root / f"seed{seed}/{s}.{e}" for e in ("h5", "csv", "json"))) for s in split_files}

    kw = dict(window=4, stride=2, batch_size=4)
    for seed in seeds:  # what one job per (variant, seed) wrote
        evaluate_model_job(cfg, name, seed, models[seed], split_files, outputs(d / "alone", seed), **kw)
    capsys.readouterr()
    summaries = evaluate_variant_job(
        cfg, name, models, split_files, {s: outputs(d / "together", s) for s in seeds}, **kw
    )
    log = capsys.readouterr().err
    client = MlflowClient(tracking_uri=cfg["tracking"]["uri"])
    exp = client.get_experiment_by_name("test-models")
    for seed in seeds:
        run = next(r for r in client.search_runs([exp.experiment_id]) if r.info.run_name == f"{name} seed{seed}")
        for s in split_files:
            assert (
                f"step predict_scans seed{seed} {s}: " in log and f"step evaluate_predictions seed{seed} {s}: " in log
            )
            alone, together = outputs(d / "alone", seed)[s], outputs(d / "together", seed)[s]
            with h5py.File(alone.predictions) as a, h5py.File(together.predictions) as t:
                assert sorted(a["scans"]) == sorted(t["scans"])
                for key in a["scans"]:
                    for ds in ("global_pred", "local_params_pred"):
                        np.testing.assert_array_equal(a["scans"][key][ds][()], t["scans"][key][ds][()])
            pd.testing.assert_frame_equal(pd.read_csv(alone.table), pd.read_csv(together.table))
            assert json.loads(open(alone.summary).read()) == json.loads(open(together.summary).read())
            assert summaries[seed][s]["seed"] == seed and summaries[seed][s]["split"] == s
            assert run.data.metrics[f"{s}_DE"] == summaries[seed][s]["metrics"]["DE"]["mean"]
    # the two seeds' models differ, so equal files above are not two copies of one seed's
    assert not pd.read_csv(outputs(d / "together", 3)["val"].table).equals(
        pd.read_csv(outputs(d / "together", 4)["val"].table)
    )
