"""MLflow tracking as a side channel: a SQLite store and artifacts under ``results/``.

Three entry points:

- :func:`init_tracking` (rule ``init_tracking``) creates the database schema and the experiment once,
  upstream of every run: several processes creating a brand-new SQLite store at once race inside
  MLflow's schema migration, while writers to an existing store are fine. It tags the experiment as
  a model-training one (``mlflow.experimentKind``) and stores the comparison view (below).
- :func:`tracked_run` wraps every job's run and yields a :class:`RunTracker`.
- :func:`log_model_run_metrics` adds a split's evaluation (``val_DE``, ``test_GPE_score``, ...,
  the per-scan CSV, the trajectory figure) to the run of the model it scores.

How a user compares runs: ONE run per trained (variant, seed) -- the training job's run, tagged
``stage=models``, ``variant``, ``seed``, ``role``, ``label`` -- holds the params, the per-epoch
curves, the validation and test metrics and the artifacts (model, figure, per-scan metrics). The
seeds of a variant are grouped with the UI's "Group by: tag variant" (mean, min or max over the
seeds in every metric column), rather than nested under a parent run: a parent would show no
metrics of its own unless some job wrote their aggregate, and the parallel seed jobs would race to
create it. The stored view ``viewStateShareKey=ablation`` opens the runs table filtered to the model
runs, grouped by variant, sorted by ``test_DE``, with the test columns shown (:func:`comparison_view`).
Other stages (priors, HITL, apply) keep their own runs, tagged ``stage`` / ``rule`` / ``variant`` / ``seed``.

Tracking never decides whether a run succeeds. Every MLflow call is guarded; the first failure
prints one line ``WARNING: MLflow tracking failed (...)`` to stderr (the rule's log) and switches
tracking off for the rest of the run, which goes on. No rule takes the database as an input.

We use :class:`mlflow.MlflowClient` with an explicit URI rather than the fluent ``mlflow.*`` API,
so there is no process-global "active run" and two runs in one process cannot mix.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

from ultrasodm.core.config_contract import untracked
from ultrasodm.core.utils import config_hash, write_json

# MLflow limits (mlflow.utils.validation): values longer than this are rejected, batches are capped.
_MAX_PARAM_VALUE = 6000
_MAX_PARAMS_PER_BATCH = 100
_MAX_METRICS_PER_BATCH = 1000
_FLUSH_EVERY_S = 2.0  # buffered metrics reach the store at least this often (live curves in the UI)
_FLUSH_EVERY_N = 200
_KEY_BAD_CHARS = re.compile(r"[^A-Za-z0-9_\-. /]")

# MLflow 3 opens an experiment on its GenAI pages unless it is tagged as model development.
EXPERIMENT_TAGS = {"mlflow.experimentKind": "custom_model_development"}
VIEW_KEY = "ablation"  # the stored comparison view: ...#/experiments/<id>/runs?viewStateShareKey=ablation
MODEL_STAGE = "models"  # the ``stage`` tag of the one run per trained (variant, seed)
MODEL_RULE = "train_model"


def _quiet_mlflow() -> None:
    """MLflow and alembic log INFO lines (schema migration, run links) we do not want in rule logs."""
    for name in ("mlflow", "alembic"):
        logging.getLogger(name).setLevel(logging.WARNING)


def _warn(what: str, exc: BaseException) -> None:
    msg = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    if len(msg) > 300:
        msg = msg[:300] + "..."
    print(
        f"WARNING: MLflow tracking failed ({what}: {type(exc).__name__}: {msg}); the run goes on without tracking",
        file=sys.stderr,
        flush=True,
    )


def _sqlite_path(uri: str) -> Path | None:
    """The file behind a ``sqlite:///relative.db`` or ``sqlite:////absolute.db`` URI, else None."""
    prefix = "sqlite:///"
    return Path(uri[len(prefix) :]) if uri.startswith(prefix) else None


def _client(tracking_cfg: Mapping[str, Any]):
    _quiet_mlflow()
    # here, not at the top: MLflow loads only for the callers that need it
    from mlflow import MlflowClient

    uri = tracking_cfg["uri"]
    db = _sqlite_path(uri)
    if db is not None:
        db.parent.mkdir(parents=True, exist_ok=True)
    # registry_uri = the same store: otherwise MLflow resolves a default registry that may not exist.
    return MlflowClient(tracking_uri=uri, registry_uri=uri)


def artifact_location(tracking_cfg: Mapping[str, Any]) -> str:
    """Where the experiment keeps its artifacts: ``<artifact_root>/<experiment>`` (absolute).

    Explicit, because with a SQLite store MLflow otherwise writes artifacts to ``./mlruns`` of
    whatever the current directory is. MLflow stores it absolute, so we make it absolute ourselves.
    """
    safe_name = re.sub(r"[^A-Za-z0-9_.-]", "_", tracking_cfg["experiment"])
    return str((Path(tracking_cfg["artifact_root"]) / safe_name).resolve())


def _get_or_create_experiment(client, tracking_cfg: Mapping[str, Any]) -> str:
    name = tracking_cfg["experiment"]
    exp = client.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    try:
        return client.create_experiment(
            name, artifact_location=artifact_location(tracking_cfg), tags=dict(EXPERIMENT_TAGS)
        )
    except Exception:
        # Another process created it between our lookup and our create.
        exp = client.get_experiment_by_name(name)
        if exp is None:
            raise
        return exp.experiment_id


@contextlib.contextmanager
def _store_lock(tracking_cfg: Mapping[str, Any]) -> Iterator[None]:
    """Hold an exclusive lock beside a SQLite store (``<db>.lock``) while it is created: two
    processes running MLflow's schema migration on one new file at once crash inside it, and the
    fold modules of cross-validation each initialise their experiment in the one store."""
    db = _sqlite_path(tracking_cfg["uri"])
    if db is None:  # a server or another backend serialises its own writes
        yield
        return
    db.parent.mkdir(parents=True, exist_ok=True)
    with open(db.with_name(db.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def init_tracking(tracking_cfg: Mapping[str, Any], marker_path: str | os.PathLike | None = None) -> dict:
    """Create the MLflow schema and experiment once; write a small JSON marker for the DAG.

    Returns the marker content: ``{"ok", "uri", "experiment", "experiment_id",
    "artifact_location", "mlflow_version", "error"}``. A failure is reported (``ok: false`` plus a
    WARNING line) but not raised: tracking must never stop the workflow.
    """
    marker: dict[str, Any] = {
        "uri": tracking_cfg["uri"],
        "experiment": tracking_cfg["experiment"],
        "artifact_location": artifact_location(tracking_cfg),
        "experiment_id": None,
        "ok": False,
        "error": None,
    }
    try:
        # here, not at the top: MLflow loads only for the callers that need it
        import mlflow

        marker["mlflow_version"] = mlflow.__version__
        with _store_lock(tracking_cfg):
            client = _client(tracking_cfg)  # creating the client on a new SQLite file runs the migrations
            experiment_id = _get_or_create_experiment(client, tracking_cfg)
        marker["experiment_id"] = experiment_id
        # (Re)set on every init: a store made by an older version gets them too.
        for key, value in EXPERIMENT_TAGS.items():
            client.set_experiment_tag(experiment_id, key, value)
        client.set_experiment_tag(
            experiment_id, f"mlflow.sharedViewState.{VIEW_KEY}", json.dumps(comparison_view(tracking_cfg))
        )
        marker["view_url"] = view_url(experiment_id)
        marker["ok"] = True
    except Exception as exc:  # side channel: report, never raise
        _warn("init", exc)
        marker["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0]
    if marker_path is not None:
        write_json(marker_path, marker)
    return marker


def comparison_view(tracking_cfg: Mapping[str, Any]) -> dict:
    """The runs-table view stored under ``VIEW_KEY`` (the UI's "share view" state, an experiment
    tag ``mlflow.sharedViewState.<key>``): model runs only, grouped by tag ``variant`` (mean over
    the seeds), sorted by the first of ``tracking.view_metrics``, those metrics as columns."""
    metrics = list(tracking_cfg.get("view_metrics") or ["test_DE"])
    return {
        "searchFilter": f"tags.stage = '{MODEL_STAGE}'",
        "orderByKey": f"metrics.`{metrics[0]}`",
        "orderByAsc": True,
        "selectedColumns": [
            "attributes.`Run Name`",
            "tags.`role`",
            *(f"metrics.`{m}`" for m in metrics),
        ],
        "groupBy": {"aggregateFunction": "average", "groupByKeys": [{"mode": "tag", "groupByData": "variant"}]},
    }


def view_url(experiment_id: str, base: str = "http://127.0.0.1:5000") -> str:
    """Where the comparison view opens (``mlflow ui`` on its default port; ``workflowType`` picks
    the UI's model-training pages)."""
    return f"{base}/#/experiments/{experiment_id}/runs?viewStateShareKey={VIEW_KEY}&workflowType=machine_learning"


def flatten_config(cfg: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """``{"a": {"b": 1}, "c": [1, 2]}`` -> ``{"a.b": "1", "c": "[1, 2]"}`` (MLflow params are strings).

    Lists stay one param (JSON) so that a list-valued key reads as it does in the YAML.
    """
    flat: dict[str, str] = {}
    for key, value in cfg.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            flat.update(flatten_config(value, prefix=f"{name}."))
        elif isinstance(value, (Mapping, list, tuple)) or value is None or isinstance(value, bool):
            flat[name] = json.dumps(value, default=str)
        else:
            flat[name] = str(value)
    return flat


def git_commit(cwd: str | os.PathLike | None = None) -> str:
    """``git rev-parse HEAD`` of ``cwd`` (default: the current directory), or ``"unknown"``."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    sha = out.stdout.strip()
    return sha if out.returncode == 0 and sha else "unknown"


class RunTracker:
    """What a tracked run logs through. Every method is safe to call when tracking is off or broken.

    Metrics are buffered and written in batches (every ``_FLUSH_EVERY_S`` seconds or
    ``_FLUSH_EVERY_N`` values, and when the run ends), so a per-step loss costs almost nothing.
    """

    def __init__(self, client=None, run_id: str | None = None):
        self._client = client
        self.run_id = run_id
        self._buffer: list = []
        self._last_flush = time.monotonic()

    @property
    def active(self) -> bool:
        return self._client is not None and self.run_id is not None

    def _guard(self, what: str, call) -> None:
        """Run ``call()`` (a closure over ``self._client``) unless tracking is off; on failure warn once."""
        if not self.active:
            return
        try:
            call()
        except Exception as exc:
            _warn(what, exc)
            self._client = None  # one warning, then silence: the run goes on untracked

    # -- metrics -------------------------------------------------------------------------------
    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        """Log ``{name: value}`` at ``step`` (default 0); NaN/inf are logged as MLflow stores them.

        Values that are not numbers (None, strings) are skipped: a metric row may carry labels, and
        a side channel must not raise over them.
        """
        if not self.active:
            return
        # here, not at the top: MLflow loads only for the callers that need it
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        for key, value in metrics.items():
            try:
                number = float(value)
            except (TypeError, ValueError):
                continue
            self._buffer.append(Metric(_clean_key(key), number, now, int(step or 0)))
        if len(self._buffer) >= _FLUSH_EVERY_N or time.monotonic() - self._last_flush > _FLUSH_EVERY_S:
            self.flush()

    def flush(self) -> None:
        pending, self._buffer = self._buffer, []
        self._last_flush = time.monotonic()
        for i in range(0, len(pending), _MAX_METRICS_PER_BATCH):
            chunk = pending[i : i + _MAX_METRICS_PER_BATCH]
            self._guard("log_metrics", lambda: self._client.log_batch(self.run_id, metrics=chunk))

    # -- params, artifacts ---------------------------------------------------------------------
    def log_params(self, params: Mapping[str, Any]) -> None:
        """Log params (nested dicts are flattened to dotted keys). A key logged twice must keep its value."""
        if not self.active:
            return
        # here, not at the top: MLflow loads only for the callers that need it
        from mlflow.entities import Param

        flat = flatten_config(params)
        items = [Param(_clean_key(k), v[:_MAX_PARAM_VALUE]) for k, v in flat.items()]
        for i in range(0, len(items), _MAX_PARAMS_PER_BATCH):
            chunk = items[i : i + _MAX_PARAMS_PER_BATCH]
            self._guard("log_params", lambda: self._client.log_batch(self.run_id, params=chunk))

    def log_artifact(self, path: str | os.PathLike, artifact_path: str | None = None) -> None:
        """Copy a file (e.g. a loss-curve CSV) into the run's artifacts."""
        if self.active:
            self._guard("log_artifact", lambda: self._client.log_artifact(self.run_id, str(path), artifact_path))

    def log_dict(self, obj: Any, name: str) -> None:
        """Store a small dict as a JSON (``name.json``) or YAML (``name.yaml``) artifact."""
        if self.active:
            self._guard("log_dict", lambda: self._client.log_dict(self.run_id, obj, name))

    def log_figure(self, fig, name: str) -> None:
        """Store a matplotlib figure as an image artifact (``name`` with its extension, e.g. ``.png``)."""
        if self.active:
            self._guard("log_figure", lambda: self._client.log_figure(self.run_id, fig, name))

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        if self.active:
            for k, v in tags.items():
                self._guard("set_tag", lambda: self._client.set_tag(self.run_id, _clean_key(k), str(v)))

    def _end(self, status: str) -> None:
        self.flush()
        if self.active:
            self._guard("end_run", lambda: self._client.set_terminated(self.run_id, status))


def _clean_key(key: str) -> str:
    """MLflow keys allow letters, digits, ``_ - . /`` and spaces; anything else becomes ``_``."""
    return _KEY_BAD_CHARS.sub("_", str(key))[:250]


def run_tags(
    *, rule: str, dataset: str, config: Mapping[str, Any], variant=None, seed=None, stage: str = "none"
) -> dict:
    """The tags every run carries (strings; ``variant``/``seed`` are ``"none"`` when not applicable).
    A run of a variant also carries the description of its config entry as its note; the scoring
    jobs add the entry's ``label`` and ``role`` (``display_tags``), so that relabelling a variant
    re-tags its runs without retraining them."""
    tags = {
        "stage": stage,
        "rule": rule,
        "variant": "none" if variant is None else str(variant),
        "seed": "none" if seed is None else str(seed),
        "dataset": dataset,
        "config_hash": config_hash(dict(config)),
        "git_commit": git_commit(),
    }
    entry = ((config.get("variants") or {}).get(variant) or {}) if variant is not None else {}
    if entry.get("description"):
        tags["mlflow.note.content"] = str(entry["description"])  # the run's description in the UI
    return tags


def display_tags(config: Mapping[str, Any], variant: str) -> dict:
    """The ``label`` and ``role`` tags of a variant's runs, from its config entry."""
    entry = (config.get("variants") or {}).get(variant) or {}
    return {"label": str(entry.get("label") or variant), "role": str(entry.get("role") or "extra")}


@contextlib.contextmanager
def tracked_run(
    tracking_cfg: Mapping[str, Any] | None,
    *,
    run_name: str,
    rule: str,
    dataset: str,
    config: Mapping[str, Any],
    variant: str | None = None,
    seed: int | None = None,
    params: Mapping[str, Any] | None = None,
    stage: str = "none",
) -> Iterator[RunTracker]:
    """Open an MLflow run for one training / evaluation job; yield a :class:`RunTracker`.

    The run is tagged (``stage, rule, variant, seed, dataset, config_hash, git_commit``; ``label``,
    ``role`` and the description of a variant's entry), gets the whole
    ``config`` as flattened params (``config.<section>.<key>``) plus ``params`` (unprefixed), and
    ends FINISHED, or FAILED if the body raises (the exception propagates unchanged). If MLflow
    cannot be reached the body still runs, with a tracker that does nothing, after one WARNING line.
    ``tracking_cfg=None`` turns tracking off silently (library use, tests).
    """
    tracker = RunTracker()
    if tracking_cfg is None:
        yield tracker
        return
    config = untracked(config)  # logged whole: the job's declared config, not a read of it
    try:
        client = _client(tracking_cfg)
        experiment_id = _get_or_create_experiment(client, tracking_cfg)
        tags = run_tags(rule=rule, dataset=dataset, config=config, variant=variant, seed=seed, stage=stage)
        run = client.create_run(experiment_id, run_name=run_name, tags=tags)
        tracker = RunTracker(client, run.info.run_id)
    except Exception as exc:
        _warn("start run", exc)
    tracker.log_params({"config": dict(config)})
    if params:
        tracker.log_params(params)
    try:
        yield tracker
    except BaseException:
        tracker._end("FAILED")
        raise
    tracker._end("FINISHED")


def _model_run_id(client, experiment_id: str, variant: str, seed: int) -> str | None:
    """The newest model run of (variant, seed): the one that trained the model being scored, since
    a scoring job runs after the training job it depends on."""
    found = client.search_runs(
        [experiment_id],
        filter_string=(
            f"tags.stage = '{MODEL_STAGE}' and tags.rule = '{MODEL_RULE}' "
            f"and tags.variant = '{variant}' and tags.seed = '{int(seed)}'"
        ),
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    return found[0].info.run_id if found else None


def log_model_run_metrics(
    cfg: Mapping[str, Any],
    variant: str,
    seed: int,
    split: str,
    summary: Mapping[str, Any],
    artifacts: Sequence[str | os.PathLike] = (),
    figure=None,
) -> str | None:
    """Add one split's evaluation to the run of the model it scores: the mean of every metric as
    ``{split}_{metric}`` (``val_DE``, ``test_GPE_score``, ...; names that sort by split, then
    metric), ``artifacts`` (files) under ``metrics/{split}/``, and ``figure()`` (a callable returning
    a matplotlib Figure, drawn only when tracking is on) as ``figures/trajectories_{split}.png``;
    the run is tagged with the variant's ``label`` and ``role`` (``display_tags``).

    The model run is found by its tags (``stage=models``, ``rule=train_model``, variant, seed; see
    :func:`_model_run_id`); MLflow lets a client write into a finished run, so its status stays
    FINISHED. Without one (e.g. ``results/mlflow/`` was deleted after training) a run of the same
    name and tags is created, so the numbers still land. Returns the run id, or None when tracking
    is off or failed (one WARNING line; the job goes on). Any job that scores a model calls this.
    """
    tracking_cfg = cfg.get("tracking")
    if not tracking_cfg:
        return None
    cfg = untracked(cfg)  # logged whole where the run is created: the job's declared config
    metrics = {
        f"{split}_{name}": m["mean"]
        for name, m in (summary.get("metrics") or {}).items()
        if isinstance(m, Mapping) and m.get("mean") is not None
    }
    try:
        client = _client(tracking_cfg)
        experiment_id = _get_or_create_experiment(client, tracking_cfg)
        run_id = _model_run_id(client, experiment_id, variant, seed)
        if run_id is None:
            tags = run_tags(
                rule="evaluate_predictions",
                dataset=cfg["data"]["name"],
                config=cfg,
                variant=variant,
                seed=seed,
                stage=MODEL_STAGE,
            )
            run = client.create_run(experiment_id, run_name=f"{variant} seed{seed}", tags=tags)
            run_id, created = run.info.run_id, True
            client.set_terminated(run_id, "FINISHED")
        else:
            created = False
    except Exception as exc:
        _warn("find model run", exc)
        return None
    tracker = RunTracker(client, run_id)
    if created:
        tracker.log_params({"config": dict(cfg)})  # as the training run would have
    tracker.set_tags(display_tags(cfg, variant))
    tracker.log_metrics(metrics)
    tracker.flush()
    for path in artifacts:
        tracker.log_artifact(path, f"metrics/{split}")
    if figure is not None and tracker.active:
        try:
            fig = figure()
        except Exception as exc:  # a figure of the side channel must not fail the scoring job
            _warn("trajectory figure", exc)
        else:
            # here, not at the top: matplotlib loads only for the callers that need it
            import matplotlib.pyplot as plt

            tracker.log_figure(fig, f"figures/trajectories_{split}.png")
            plt.close(fig)
    return run_id if tracker.active else None
