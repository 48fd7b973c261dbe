"""Runs can be compared by variant in the MLflow UI: a real ``mlflow server`` on 127.0.0.1 over a
store filled by the project's own tracked jobs, queried through the REST API the UI itself uses.

The store holds tiny real runs of ``train_model_job`` (the Linear variant: no network, so training
is instant) and ``evaluate_predictions_job`` for two variants x two seeds; the test finds exactly one
run per (rule, variant, seed) with the expected tags, params and metrics, and filters by variant
as the UI's search box does. A second test (slow) does the same on the tiny end-to-end run's store.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
VARIANTS = ["linear", "baseline"]
SEEDS = [0, 1]
START_TIMEOUT_S = 90  # the server takes ~15 s to start on an idle 2-core machine


def free_port() -> int:
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


REQUEST_TIMEOUT_S = 120  # a search returns every run's params (the whole flattened config): large


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=REQUEST_TIMEOUT_S) as r:
        return json.loads(r.read())


def _post(url: str, body: dict) -> dict:
    req = urllib.request.Request(url, data=json.dumps(body).encode(), headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=REQUEST_TIMEOUT_S) as r:
        return json.loads(r.read())


@contextlib.contextmanager
def mlflow_server(uri: str, tmp: Path):
    """``mlflow server --backend-store-uri <uri> --host 127.0.0.1 --port <free>``; yields the base URL.
    The server (and its workers: its own process group) is terminated on exit, whatever happens."""
    port = free_port()
    log = open(tmp / "mlflow_server.log", "w")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "mlflow",
            "server",
            "--backend-store-uri",
            uri,
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--workers",
            "1",
            "--default-artifact-root",
            str(tmp / "server-artifacts"),
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        cwd=tmp,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            if proc.poll() is not None:
                raise AssertionError(
                    f"mlflow server exited (rc={proc.returncode}):\n{(tmp / 'mlflow_server.log').read_text()[-3000:]}"
                )
            try:
                with urllib.request.urlopen(f"{base}/health", timeout=2) as r:
                    if r.status == 200:
                        break
            except (urllib.error.URLError, ConnectionError, OSError):
                pass
            if time.monotonic() > deadline:
                raise AssertionError(f"mlflow server not up after {START_TIMEOUT_S} s")
            time.sleep(0.5)
        yield base
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        log.close()


def search_runs(base: str, experiment: str, filter_string: str = "") -> list[dict]:
    exp = _get(f"{base}/api/2.0/mlflow/experiments/get-by-name?experiment_name={urllib.request.quote(experiment)}")
    body = {"experiment_ids": [exp["experiment"]["experiment_id"]], "max_results": 1000, "filter": filter_string}
    return _post(f"{base}/api/2.0/mlflow/runs/search", body).get("runs", [])


def as_dicts(run: dict) -> tuple[dict, dict, dict]:
    """(tags, params, metrics) of a REST run as plain dicts."""
    data = run["data"]
    return (
        {t["key"]: t["value"] for t in data.get("tags", [])},
        {p["key"]: p["value"] for p in data.get("params", [])},
        {m["key"]: m["value"] for m in data.get("metrics", [])},
    )


def _project_config(tmp: Path) -> dict:
    """The default config, validated (defaults filled), with a store under ``tmp``."""
    from snakemake.utils import validate

    cfg = yaml.safe_load((REPO / "config" / "config.yaml").read_text())
    validate(cfg, str(REPO / "workflow" / "schemas" / "config.schema.yaml"))
    cfg["tracking"] = {
        "uri": f"sqlite:///{tmp / 'mlflow' / 'mlflow.db'}",
        "artifact_root": str(tmp / "mlflow" / "artifacts"),
        "experiment": "ultrasodm-ui-test",
    }
    cfg["data"]["name"] = "tiny-ui-test"
    cfg["seeds"] = SEEDS
    return cfg


@pytest.fixture(scope="module")
def filled_store(tmp_path_factory):
    """A store with train (Linear) and evaluate runs of two variants x two seeds, by the project's jobs."""
    from testkit.reporting import write_fake_runs
    from ultrasodm.core.tracking import init_tracking
    from ultrasodm.metrics.evaluation import evaluate_predictions_job
    from ultrasodm.training.jobs import train_model_job

    tmp = tmp_path_factory.mktemp("mlflow_ui")
    cfg = _project_config(tmp)
    assert init_tracking(cfg["tracking"])["ok"]
    root = write_fake_runs(tmp, VARIANTS, SEEDS, n_scans=2, n_frames=20)
    cache = root / "results" / "cache" / "test.h5"
    summaries = {}
    for v in VARIANTS:
        for s in SEEDS:
            run = root / "results" / "metrics" / v / f"seed{s}"
            summaries[(v, s)] = evaluate_predictions_job(
                cfg,
                v,
                s,
                root / "results" / "predictions" / v / f"seed{s}" / "test.h5",
                cache,
                run / "tracked_per_scan.csv",
                run / "tracked_summary.json",
            )
    for s in SEEDS:
        out = root / "results" / "models" / "linear" / f"seed{s}"
        train_model_job(
            cfg, "linear", s, {"train_cache": cache, "val_cache": cache}, out / "model.pt", out / "tracked_stats.json"
        )
    return tmp, cfg, summaries


@pytest.mark.slow  # the server alone takes ~15 s to start
def test_mlflow_server_shows_one_run_per_variant_and_seed(filled_store):
    tmp, cfg, summaries = filled_store
    with mlflow_server(cfg["tracking"]["uri"], tmp) as base:
        runs = search_runs(base, cfg["tracking"]["experiment"])
        by_key = {}
        for run in runs:
            tags, params, metrics = as_dicts(run)
            assert run["info"]["status"] == "FINISHED"
            by_key.setdefault((tags["rule"], tags["variant"], tags["seed"]), []).append((tags, params, metrics))
        expected = {("evaluate_predictions", v, str(s)) for v in VARIANTS for s in SEEDS}
        expected |= {("train_model", "linear", str(s)) for s in SEEDS}
        assert set(by_key) == expected
        assert all(len(found) == 1 for found in by_key.values()), "a (rule, variant, seed) has several runs"

        for (v, s), summary in summaries.items():
            tags, params, metrics = by_key[("evaluate_predictions", v, str(s))][0]
            assert tags["dataset"] == "tiny-ui-test"
            assert len(tags["config_hash"]) == 12 and tags["git_commit"]
            assert params["config.data.name"] == "tiny-ui-test"
            assert params["config.tracking.experiment"] == "ultrasodm-ui-test"
            assert json.loads(params["config.seeds"]) == SEEDS
            for name in ("DE", "FD", "HD", "GPE", "final_score"):
                assert metrics[f"test_{name}"] == pytest.approx(summary["metrics"][name]["mean"], rel=1e-9)
        tags, params, metrics = by_key[("train_model", "linear", "0")][0]
        assert params["variant_spec.model"] == "constant_motion"
        assert "n_parameters" in params and "wall_s" in metrics

        # Comparing by variant, as in the UI's search box: the filter returns exactly that variant's runs.
        baseline = search_runs(
            base, cfg["tracking"]["experiment"], "tags.variant = 'baseline' and tags.rule = 'evaluate_predictions'"
        )
        assert sorted(as_dicts(r)[0]["seed"] for r in baseline) == ["0", "1"]
        assert {as_dicts(r)[0]["variant"] for r in baseline} == {"baseline"}


def test_readme_command_opens_the_run_store_on_localhost():
    readme = (REPO / "README.md").read_text()
    cfg = yaml.safe_load((REPO / "config" / "config.yaml").read_text())
    uri = cfg["tracking"]["uri"]
    line = next((ln for ln in readme.splitlines() if ln.strip().startswith("mlflow ui")), None)
    assert line is not None, "README has no `mlflow ui` command"
    assert f"--backend-store-uri {uri}" in line
    assert "--host 127.0.0.1" in line


@pytest.mark.slow
def test_tiny_run_store_has_one_run_per_variant_and_seed(tiny_run, tmp_path):
    """The tiny end-to-end run's store: one training run and one test-split evaluation run per
    (variant, seed). Evaluation runs of other splits (validation, for model selection) carry
    ``val_*`` metrics instead of ``test_*`` ones and are not counted here."""
    cfg = yaml.safe_load((tiny_run / "config" / "config.yaml").read_text())
    db = tiny_run / cfg["tracking"]["uri"].removeprefix("sqlite:///")
    assert db.exists(), f"no MLflow store at {db}"
    with mlflow_server(f"sqlite:///{db}", tmp_path) as base:
        runs = {
            rule: [as_dicts(r) for r in search_runs(base, cfg["tracking"]["experiment"], f"tags.rule = '{rule}'")]
            for rule in ("train_model", "evaluate_predictions")
        }
    for v in cfg["variants"]:
        for s in cfg["seeds"]:

            def mine(rule):
                return [(t, p, m) for t, p, m in runs[rule] if (t.get("variant"), t.get("seed")) == (v, str(s))]

            assert len(mine("train_model")) == 1, f"train_model {v} seed {s}: {len(mine('train_model'))} runs"
            test_runs = [m for _, _, m in mine("evaluate_predictions") if "test_DE" in m]
            assert len(test_runs) == 1, f"evaluate_predictions {v} seed {s}: {len(test_runs)} test-split runs"
            summary = json.loads((tiny_run / "results" / "metrics" / v / f"seed{s}" / "test_summary.json").read_text())
            assert test_runs[0]["test_DE"] == pytest.approx(summary["metrics"]["DE"]["mean"], rel=1e-9)
