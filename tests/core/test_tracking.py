"""MLflow tracking: schema/experiment creation, two parallel writers, the side-channel failure mode."""

import fcntl
import json
import subprocess
import sys

import pytest

from ultrasodm.core import tracking
from ultrasodm.core.tracking import (
    VIEW_KEY,
    flatten_config,
    git_commit,
    init_tracking,
    log_model_run_metrics,
    tracked_run,
)


def _tracking_cfg(tmp_path):
    return {
        "uri": f"sqlite:///{tmp_path / 'mlflow' / 'mlflow.db'}",  # absolute path: sqlite:////tmp/...
        "artifact_root": str(tmp_path / "mlflow" / "artifacts"),
        "experiment": "unit-test",
    }


@pytest.fixture(scope="module")
def initialised(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tracking")
    cfg = _tracking_cfg(tmp)
    marker = init_tracking(cfg, tmp / "initialised.json")
    return tmp, cfg, marker


def _client(cfg):
    from mlflow import MlflowClient

    return MlflowClient(tracking_uri=cfg["uri"])


def test_init_creates_experiment_with_artifacts_under_root(initialised):
    tmp, cfg, marker = initialised
    assert marker["ok"] and marker["error"] is None
    assert json.loads((tmp / "initialised.json").read_text()) == marker
    exp = _client(cfg).get_experiment_by_name("unit-test")
    assert exp.experiment_id == marker["experiment_id"]
    assert exp.artifact_location.startswith(str(tmp / "mlflow" / "artifacts"))
    # Idempotent: a second init finds the same experiment.
    assert init_tracking(cfg)["experiment_id"] == marker["experiment_id"]


def test_experiment_opens_on_the_runs_table_with_the_stored_view(initialised):
    tmp, cfg, marker = initialised
    tags = _client(cfg).get_experiment(marker["experiment_id"]).tags
    assert tags["mlflow.experimentKind"] == "custom_model_development"
    view = json.loads(tags[f"mlflow.sharedViewState.{VIEW_KEY}"])
    assert view["searchFilter"] == "tags.stage = 'models'"
    assert view["groupBy"]["groupByKeys"] == [{"mode": "tag", "groupByData": "variant"}]
    assert view["orderByKey"] == "metrics.`test_DE`" and "metrics.`test_DE`" in view["selectedColumns"]
    assert marker["view_url"].endswith(
        f"#/experiments/{marker['experiment_id']}/runs?viewStateShareKey={VIEW_KEY}&workflowType=machine_learning"
    )


WRITER = """
import json, sys
from ultrasodm.core.tracking import tracked_run
cfg = json.loads(sys.argv[1]); name = sys.argv[2]; seed = int(sys.argv[3])
with tracked_run(cfg["tracking"], run_name=name, rule="unit_rule", variant="v1", seed=seed,
                 dataset="tiny", config=cfg, params={"extra": {"k": 1}}) as run:
    assert run.active
    for step in range(60):
        run.log_metrics({"loss": 1.0 / (step + 1)}, step=step)
    run.log_dict({"name": name}, "summary.json")
"""


def test_two_parallel_runs_both_land(initialised):
    tmp, cfg, marker = initialised
    config = {"tracking": cfg, "data": {"name": "tiny"}, "contrastive": {"steps": 3}}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", WRITER, json.dumps(config), f"writer{i}", str(i)],
            cwd=tmp,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    outs = [p.communicate(timeout=120) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err
        assert "WARNING" not in err, err

    client = _client(cfg)
    runs = client.search_runs([marker["experiment_id"]], filter_string="tags.rule = 'unit_rule'")
    assert sorted(r.info.run_name for r in runs) == ["writer0", "writer1"]
    for r in runs:
        assert r.info.status == "FINISHED"
        tags = r.data.tags
        assert tags["variant"] == "v1" and tags["dataset"] == "tiny"
        assert tags["seed"] == r.info.run_name[-1]
        assert len(tags["config_hash"]) == 12 and tags["git_commit"]
        assert r.data.params["config.contrastive.steps"] == "3"
        assert r.data.params["extra.k"] == "1"
        history = client.get_metric_history(r.info.run_id, "loss")
        assert sorted(m.step for m in history) == list(range(60))
        assert [a.path for a in client.list_artifacts(r.info.run_id)] == ["summary.json"]
        assert r.info.artifact_uri.replace("file://", "").startswith(str(tmp / "mlflow" / "artifacts"))


def test_failed_body_marks_run_failed_and_reraises(initialised):
    tmp, cfg, marker = initialised
    with pytest.raises(RuntimeError, match="boom"):
        with tracked_run(cfg, run_name="crash", rule="crash_rule", dataset="tiny", config={}) as run:
            run.log_metrics({"x": 1.0, "label": "not a number", "none": None}, step=0)
            raise RuntimeError("boom")
    (r,) = _client(cfg).search_runs([marker["experiment_id"]], filter_string="tags.rule = 'crash_rule'")
    assert r.info.status == "FAILED"
    assert r.data.metrics == {"x": 1.0}  # flushed before the run ends; non-numbers skipped


def test_bad_uri_warns_once_and_run_goes_on(capsys):
    bad = {"uri": "bogus://nowhere", "artifact_root": "unused", "experiment": "x"}
    ran = False
    with tracked_run(bad, run_name="r", rule="r", dataset="d", config={"a": 1}) as run:
        run.log_metrics({"loss": 1.0}, step=1)
        run.log_params({"p": 2})
        run.log_dict({"a": 1}, "a.json")
        ran = True
    assert ran and not run.active
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("WARNING: MLflow tracking failed (start run:")
    assert "bogus://nowhere" in err[0]


def test_init_with_unusable_store_reports_without_raising(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    cfg = {"uri": f"sqlite:///{blocker / 'mlflow.db'}", "artifact_root": str(tmp_path), "experiment": "x"}
    marker = init_tracking(cfg, tmp_path / "marker.json")
    assert marker["ok"] is False and marker["error"]
    assert json.loads((tmp_path / "marker.json").read_text())["ok"] is False
    assert "WARNING: MLflow tracking failed (init:" in capsys.readouterr().err


def _lock_is_free(cfg) -> bool:
    db = tracking._sqlite_path(cfg["uri"])
    with open(db.with_name(db.name + ".lock"), "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        fcntl.flock(f, fcntl.LOCK_UN)
        return True


def test_init_creates_the_store_under_an_exclusive_lock(tmp_path, monkeypatch):
    """Cross-validation's fold modules initialise their experiments in one new store at once: the
    schema migration and the experiment creation run under the store's lock, one process at a time."""
    cfg = _tracking_cfg(tmp_path)
    seen = []
    create = tracking._get_or_create_experiment

    def checked_create(client, tracking_cfg):
        seen.append(_lock_is_free(cfg))
        return create(client, tracking_cfg)

    monkeypatch.setattr(tracking, "_get_or_create_experiment", checked_create)
    assert init_tracking(cfg)["ok"] is True
    assert seen == [False] and _lock_is_free(cfg)  # held while creating, released after


def test_flatten_config_uses_dotted_keys():
    flat = flatten_config({"a": {"b": 1, "c": {"d": "x"}}, "l": [1, 2], "n": None, "t": True, "e": {}})
    assert flat == {"a.b": "1", "a.c.d": "x", "l": "[1, 2]", "n": "null", "t": "true", "e": "{}"}


def test_git_commit_outside_a_repository_is_unknown(tmp_path):
    assert git_commit(cwd=tmp_path) == "unknown"


def _model_run(config, variant, seed):
    with tracked_run(
        config["tracking"],
        run_name=f"{variant} seed{seed}",
        rule="train_model",
        stage="models",
        variant=variant,
        seed=seed,
        dataset="tiny",
        config=config,
    ) as run:
        run.log_metrics({"train_total": 1.0}, step=1)
    return run.run_id


def _summary(de):
    return {"metrics": {"DE": {"mean": de, "sd": 0.1}, "GPE_score": {"mean": 0.5, "sd": None}, "GLE": {"mean": None}}}


def test_evaluation_lands_in_the_finished_model_run(initialised, tmp_path):
    tmp, cfg, marker = initialised
    config = {
        "tracking": cfg,
        "data": {"name": "tiny"},
        "variants": {"m1": {"label": "Model one", "role": "full", "description": "the first model"}},
    }
    run_id = _model_run(config, "m1", 0)
    other = _model_run(config, "m1", 1)
    table = tmp_path / "test_per_scan.csv"
    table.write_text("key,DE\na,1.0\n")
    fig_calls = []

    def figure():
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig_calls.append(1)
        return plt.figure()

    assert log_model_run_metrics(config, "m1", 0, "test", _summary(1.5), [table], figure) == run_id
    assert log_model_run_metrics(config, "m1", 0, "val", _summary(2.5)) == run_id
    client = _client(cfg)
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED" and run.info.run_name == "m1 seed0"
    assert run.data.metrics["test_DE"] == 1.5 and run.data.metrics["val_DE"] == 2.5
    assert run.data.metrics["test_GPE_score"] == 0.5 and "test_GLE" not in run.data.metrics
    assert run.data.tags["label"] == "Model one" and run.data.tags["role"] == "full"
    assert run.data.tags["mlflow.note.content"] == "the first model"
    paths = {a.path for a in client.list_artifacts(run_id, "metrics/test")}
    assert paths == {"metrics/test/test_per_scan.csv"}
    assert {a.path for a in client.list_artifacts(run_id, "figures")} == {"figures/trajectories_test.png"}
    assert fig_calls == [1]
    assert "test_DE" not in client.get_run(other).data.metrics  # the other seed's run is untouched
    # no model run (the store was made after training): a run of the same name and tags takes the numbers
    orphan = log_model_run_metrics(config, "m1", 7, "test", _summary(3.0))
    found = client.get_run(orphan)
    assert found.info.run_name == "m1 seed7" and found.data.tags["stage"] == "models"
    assert found.data.metrics["test_DE"] == 3.0
    # tracking off: nothing is drawn, nothing raised
    assert log_model_run_metrics({**config, "tracking": None}, "m1", 0, "test", _summary(1.0), [], figure) is None
    assert fig_calls == [1]


EVALUATOR = """
import json, sys
from ultrasodm.core.tracking import log_model_run_metrics
config = json.loads(sys.argv[1]); split = sys.argv[2]
for i in range(20):
    log_model_run_metrics(config, "m2", 0, split, {"metrics": {f"M{i}": {"mean": float(i)}}})
"""


def test_two_parallel_evaluations_write_into_one_model_run(initialised):
    """The val and test evaluation of one model run at once and both write into its run."""
    tmp, cfg, marker = initialised
    config = {"tracking": cfg, "data": {"name": "tiny"}, "variants": {"m2": {}}}
    run_id = _model_run(config, "m2", 0)
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", EVALUATOR, json.dumps(config), split],
            cwd=tmp,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for split in ("val", "test")
    ]
    for p in procs:
        _, err = p.communicate(timeout=180)
        assert p.returncode == 0, err
        assert "WARNING" not in err, err
    metrics = _client(cfg).get_run(run_id).data.metrics
    assert {k for k in metrics if k[:4] in ("val_", "test")} == {
        f"{s}_M{i}" for s in ("val", "test") for i in range(20)
    }
