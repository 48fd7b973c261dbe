"""Runs can be compared by variant in the MLflow UI: a real ``mlflow server`` on 127.0.0.1 over a
store filled by the project's own tracked jobs, queried through the REST API the UI itself uses, and
rendered by headless Chromium (the runs table as a user sees it).

The store holds tiny real runs of ``train_model_job`` (the config's constant-motion variant: no
network, so training is instant) and ``evaluate_predictions_job`` for two variants x two seeds; the
tests find exactly one model run per (variant, seed) holding the test metrics, filter by variant as
the UI's search box does, and open the stored comparison view in Chromium. Slow tests do the same on
the tiny end-to-end run's store.
"""

from __future__ import annotations

import contextlib
import html
import json
import os
import re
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

from testkit import browser
from ultrasodm.models.variants import variant_runs, variant_seeds

REPO = Path(__file__).resolve().parents[2]
SEEDS = [0, 1]
CHROMIUM = browser.CHROMIUM
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None,
    reason="Debian's 'chromium' is not installed (setup.sh installs it; apt-get install chromium)",
)


def _variants() -> list[str]:
    """Two variants of the default config: its constant-motion one (trains instantly) and the first
    network after it (evaluated only: its model runs come from the evaluation's fallback)."""
    cfg = yaml.safe_load((REPO / "config" / "config.yaml").read_text())
    constant = next(n for n, e in cfg["variants"].items() if e.get("model") == "constant_motion")
    network = next(n for n, e in cfg["variants"].items() if e.get("model", "network") == "network")
    return [constant, network]


VARIANTS = _variants()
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
    """A store with model runs of two variants x two seeds (the constant-motion one trained, both
    evaluated on the test split) made by the project's jobs."""
    from testkit.reporting import write_fake_runs
    from ultrasodm.core.tracking import init_tracking
    from ultrasodm.metrics.evaluation import evaluate_predictions_job
    from ultrasodm.training.jobs import train_model_job

    tmp = tmp_path_factory.mktemp("mlflow_ui")
    cfg = _project_config(tmp)
    marker = init_tracking(cfg["tracking"])
    assert marker["ok"]
    root = write_fake_runs(tmp, VARIANTS, SEEDS, n_scans=2, n_frames=20)
    cache = root / "results" / "cache" / "test.h5"
    trained = VARIANTS[0]
    for s in SEEDS:
        out = root / "results" / "models" / trained / f"seed{s}"
        train_model_job(
            cfg, trained, s, {"train_cache": cache, "val_cache": cache}, out / "model.pt", out / "tracked_stats.json"
        )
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
                run / "test_per_scan.csv",
                run / "test_summary.json",
            )
    return tmp, cfg, summaries, marker


@pytest.mark.slow  # the server alone takes ~15 s to start
def test_mlflow_server_shows_one_model_run_per_variant_and_seed(filled_store):
    tmp, cfg, summaries, _ = filled_store
    with mlflow_server(cfg["tracking"]["uri"], tmp) as base:
        runs = search_runs(base, cfg["tracking"]["experiment"])
        by_key = {}
        for run in runs:
            tags, params, metrics = as_dicts(run)
            assert run["info"]["status"] == "FINISHED"
            assert tags["stage"] == "models"
            by_key.setdefault((tags["variant"], tags["seed"]), []).append((run, tags, params, metrics))
        assert set(by_key) == {(v, str(s)) for v in VARIANTS for s in SEEDS}
        assert all(len(found) == 1 for found in by_key.values()), "a (variant, seed) has several runs"

        for (v, s), summary in summaries.items():
            run, tags, params, metrics = by_key[(v, str(s))][0]
            assert run["info"]["run_name"] == f"{v} seed{s}"
            assert tags["dataset"] == "tiny-ui-test" and tags["label"] == cfg["variants"][v]["label"]
            assert len(tags["config_hash"]) == 12 and tags["git_commit"]
            assert params["config.data.name"] == "tiny-ui-test"
            assert params["config.tracking.experiment"] == "ultrasodm-ui-test"
            assert json.loads(params["config.seeds"]) == SEEDS
            for name in ("DE", "FD", "HD", "GPE", "GPE_score", "final_score"):
                assert metrics[f"test_{name}"] == pytest.approx(summary["metrics"][name]["mean"], rel=1e-9)
        run, tags, params, metrics = by_key[(VARIANTS[0], "0")][0]
        assert tags["rule"] == "train_model"
        assert params["variant_spec.model"] == "constant_motion"
        assert "n_parameters" in params and "wall_s" in metrics
        assert float(params["lr"]) == cfg["training"]["lr"]  # no rate of its own: the shared one

        # Comparing by variant, as in the UI's search box: the filter returns exactly that variant's runs.
        picked = search_runs(
            base, cfg["tracking"]["experiment"], f"tags.variant = '{VARIANTS[1]}' and tags.stage = 'models'"
        )
        assert sorted(as_dicts(r)[0]["seed"] for r in picked) == ["0", "1"]
        assert {as_dicts(r)[0]["variant"] for r in picked} == {VARIANTS[1]}


def page_text(dom: str) -> str:
    """The visible text of a dumped DOM (scripts and styles dropped, whitespace collapsed)."""
    text = re.sub(r"<script.*?</script>|<style.*?</style>", " ", dom, flags=re.S)
    return html.unescape(re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", text)))


def render_ui(url: str, tmp: Path) -> str:
    """The DOM of ``url`` after MLflow's single-page app has fetched and rendered it (headless
    Chromium; the virtual-time budget lets the app's requests and timers run before the dump)."""
    args = [
        "--window-size=2400,1400",  # wide: every column of the view is laid out (the grid virtualises)
        "--virtual-time-budget=30000",
        "--dump-dom",
        url,
    ]
    proc = browser.chromium(args, tmp, timeout=180)
    assert proc.returncode == 0 and "<html" in proc.stdout, f"chromium failed:\n{proc.stderr[-2000:]}"
    return proc.stdout


def check_comparison_view(base: str, experiment_id: str, runs, tmp: Path, metric="test_DE") -> str:
    """Open the stored comparison view as a user's browser does; the runs table (not the GenAI
    pages) shows a group per variant, each seed's run and the test-metric column."""
    from ultrasodm.core.tracking import view_url

    text = page_text(render_ui(view_url(experiment_id, base), tmp))
    assert "Send your first trace" not in text, "the UI opened on its GenAI pages"
    assert "error loading shared view state" not in text.lower(), text[:2000]
    assert "Group by: variant" in text, text[:2000]
    assert metric in text, f"no {metric} column:\n{text[:2000]}"
    for v in dict.fromkeys(v for v, _ in runs):
        assert f"Group: {v}" in text, f"no group of {v}:\n{text[:2000]}"
    for v, s in runs:  # (variant, seed) of every model run: a variant may train its own seeds
        assert f"{v} seed{s}" in text, f"no run {v} seed{s}:\n{text[:2000]}"
    assert f"{len(runs)} matching runs" in text
    return text


@pytest.mark.slow
@needs_chromium
def test_ui_runs_table_shows_the_variants_with_a_test_metric_column(filled_store):
    tmp, cfg, summaries, marker = filled_store
    with mlflow_server(cfg["tracking"]["uri"], tmp) as base:
        text = check_comparison_view(base, marker["experiment_id"], [(v, s) for v in VARIANTS for s in SEEDS], tmp)
    # the grouped row carries the mean over the seeds of the first variant's test_DE, as the UI rounds it
    mean = sum(summaries[(VARIANTS[0], s)]["metrics"]["DE"]["mean"] for s in SEEDS) / len(SEEDS)
    shown = [float(x) for x in re.findall(r"([0-9]+\.?[0-9]*) \(average\)", text)]
    assert any(abs(x - mean) <= 0.01 * abs(mean) + 0.01 for x in shown), (mean, shown)


def test_readme_command_opens_the_run_store_on_localhost():
    readme = (REPO / "README.md").read_text()
    cfg = yaml.safe_load((REPO / "config" / "config.yaml").read_text())
    uri = cfg["tracking"]["uri"]
    line = next((ln for ln in readme.splitlines() if ln.strip().startswith("mlflow ui")), None)
    assert line is not None, "README has no `mlflow ui` command"
    assert f"--backend-store-uri {uri}" in line
    assert "--host 127.0.0.1" in line


@pytest.mark.slow
def test_tiny_run_store_has_one_model_run_per_variant_and_seed(tiny_run, tmp_path):
    """The tiny end-to-end run's store: one model run per (variant, seed) holding its training
    curves, its validation and test metrics and its artifacts; the UI renders them (Chromium)."""
    cfg = yaml.safe_load((tiny_run / "config" / "config.yaml").read_text())
    db = tiny_run / cfg["tracking"]["uri"].removeprefix("sqlite:///")
    assert db.exists(), f"no MLflow store at {db}"
    marker = json.loads((tiny_run / "results" / "mlflow" / "initialised.json").read_text())
    with mlflow_server(f"sqlite:///{db}", tmp_path) as base:
        runs = [as_dicts(r) for r in search_runs(base, cfg["tracking"]["experiment"], "tags.stage = 'models'")]
        others = search_runs(base, cfg["tracking"]["experiment"], "tags.stage != 'models'")
        if CHROMIUM is not None:
            check_comparison_view(base, marker["experiment_id"], variant_runs(cfg), tmp_path)
    assert {as_dicts(r)[0]["stage"] for r in others} <= {"priors", "hitl", "apply"}
    assert len(runs) == len(variant_runs(cfg))
    for v in cfg["variants"]:
        for s in variant_seeds(cfg, v):
            mine = [(t, m) for t, _, m in runs if (t.get("variant"), t.get("seed")) == (v, str(s))]
            assert len(mine) == 1, f"{v} seed {s}: {len(mine)} model runs"
            tags, metrics = mine[0]
            assert tags["rule"] == "train_model"
            assert "test_DE" in metrics and "test_final_score" in metrics
            if cfg["variants"][v].get("model", "network") == "network":  # per-epoch curves of a trained network
                assert "train_total" in metrics and "val_total" in metrics
            for split in ("val", "test"):  # the validation split is scored where a stage uses it (apply)
                path = tiny_run / "results" / "metrics" / v / f"seed{s}" / f"{split}_summary.json"
                if path.exists():
                    summary = json.loads(path.read_text())
                    assert metrics[f"{split}_DE"] == pytest.approx(summary["metrics"]["DE"]["mean"], rel=1e-9)
