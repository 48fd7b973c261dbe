"""MLflow tracking: schema/experiment creation, two parallel writers, the side-channel failure mode."""

import json
import subprocess
import sys

import pytest

from ultrasodm.core.tracking import flatten_config, git_commit, init_tracking, tracked_run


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


def test_flatten_config_uses_dotted_keys():
    flat = flatten_config({"a": {"b": 1, "c": {"d": "x"}}, "l": [1, 2], "n": None, "t": True, "e": {}})
    assert flat == {"a.b": "1", "a.c.d": "x", "l": "[1, 2]", "n": "null", "t": "true", "e": "{}"}


def test_git_commit_outside_a_repository_is_unknown(tmp_path):
    assert git_commit(cwd=tmp_path) == "unknown"
