"""The workflow as a user runs it: the default DAG plans, bad config stops early, a tiny run works."""

from __future__ import annotations

import json
import math
import re

import pandas as pd
import pytest
import yaml

from testkit.config import REPO, load_config
from testkit.config import tiny_workflow_config as tiny_config
from testkit.workflow import job_counts, prepare_workdir, snakemake
from ultrasodm.hitl.plan import hitl_variants
from ultrasodm.models.variants import hitl_seeds, variant_runs, variant_seeds


def default_workdir(tmp_path):
    """A working directory of its own holding the default config: the dry runs plan the whole DAG
    whatever the checkout holds (a finished run, a half-finished one, or none)."""
    return prepare_workdir(tmp_path, yaml.safe_load((REPO / "config" / "config.yaml").read_text()))


@pytest.fixture(scope="module")
def default_plan(tmp_path_factory) -> str:
    """The dry run of the default config with `--cores 2`, as a newcomer's first run plans it."""
    proc = snakemake(default_workdir(tmp_path_factory.mktemp("default_dag")), "-n", "--cores", "2", timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout + proc.stderr


def test_default_dag_dry_run_plans_every_stage(default_plan):
    for rule in [
        "simulate_dataset",
        "validate_dataset",
        "split_subjects",
        "preprocess",
        "precompute_flow",
        "pretrain_contrastive",
        "embed_frames",
        "group_frames",
        "init_tracking",
        "train_model",
        "evaluate_model",
        "predict_uncertainty",
        "calibrate_uncertainty",
        "apply_best_model",
        "benchmark_machine_speed",
        "collect_benchmarks",
    ]:
        assert f"rule {rule}:" in default_plan, f"{rule} missing from the default DAG"


def test_default_dag_pays_start_up_once_per_variant(default_plan):
    """Training is one job per (variant, seed); prediction and scoring of every seed and split one
    job per variant, and so is the whole apply stage: start-up (~5-10 s of imports per job) is not
    multiplied by seeds, splits and steps."""
    cfg = load_config()
    counts = job_counts(default_plan)
    runs = len(variant_runs(cfg))  # each variant with its own seeds, or the top-level ones
    assert counts["train_model"] == runs > len(cfg["variants"]) * 3
    # one evaluate rule per seed list (evaluate_model, evaluate_model_seeds_0_1_2), a job per variant
    evaluate = sum(n for rule, n in counts.items() if rule.startswith("evaluate_model"))
    assert evaluate == len(cfg["variants"])
    assert counts["apply_best_model"] == len(cfg["apply"]["variants"])  # the configured ones
    # MC prediction per (variant, HITL seed); the estimator comparison and calibration once per variant
    hitl = hitl_variants(cfg)
    assert counts["predict_uncertainty"] == len(hitl) * len(hitl_seeds(cfg))
    assert counts["calibrate_uncertainty"] == counts["benchmark_estimators"] == len(hitl)
    assert sum(counts.values()) <= runs * 2 + len(cfg["variants"]) + 50, counts


def test_benchmarks_ask_for_every_core(default_plan):
    """A benchmark job takes all `--cores`, so nothing runs beside it while it is timed."""
    blocks = default_plan.split("\n\n")
    benchmarks = [b for b in blocks if re.search(r"^\s*rule benchmark_\w+:", b, re.M)]
    assert len(benchmarks) >= 4
    for block in benchmarks:
        assert re.search(r"^\s*threads: 2$", block, re.M), block


def test_default_dag_trains_every_variant_for_every_seed(tmp_path):
    cfg = load_config()
    proc = snakemake(default_workdir(tmp_path), "-n", "--summary", timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for variant, seed in variant_runs(cfg):
        assert f"results/metrics/{variant}/seed{seed}/test_summary.json" in proc.stdout
    assert "reports/tables/ablation_effects.csv" in proc.stdout


@pytest.mark.parametrize(
    "override, key",
    [
        ({"training": {"epocs": 3}}, "epocs"),
        ({"flow": {"method": "lucas-kanade"}}, "method"),
        ({"simulate": {"n_frames": 3}}, "n_frames"),
        ({"unknown_section": {}}, "unknown_section"),
    ],
)
def test_bad_config_stops_before_any_job(tmp_path, override, key):
    workdir = prepare_workdir(tmp_path, tiny_config(override))
    proc = snakemake(workdir, "--cores", "1", timeout=120)
    assert proc.returncode != 0
    assert key in proc.stderr + proc.stdout
    assert not (workdir / "results").exists(), "a job ran despite the invalid config"


def test_tiny_run_evaluates_every_variant(tiny_run):
    cfg = yaml.safe_load((tiny_run / "config" / "config.yaml").read_text())
    assert variant_seeds(cfg, "linear") != variant_seeds(cfg, "flow")  # two evaluate rules ran
    for variant in cfg["variants"]:
        for seed in variant_seeds(cfg, variant):
            run_dir = tiny_run / "results" / "metrics" / variant / f"seed{seed}"
            table = pd.read_csv(run_dir / "test_per_scan.csv")
            assert len(table) >= 1
            summary = json.loads((run_dir / "test_summary.json").read_text())
            blob = json.dumps(summary)
            assert "DE" in blob and "GPE" in blob
            de = table["DE"].to_numpy()
            assert all(math.isfinite(v) and v >= 0 for v in de), (variant, de)


def test_tiny_run_is_complete_nothing_left_to_do(tiny_run):
    proc = snakemake(tiny_run, "-n", timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Nothing to be done" in proc.stdout + proc.stderr


def test_tiny_run_runtime_table_covers_every_rule(tiny_run):
    """Every rule of the run but the collector itself is benchmarked, so the runtime table shows
    all of the reproduction's time, not only the costly rules."""
    proc = snakemake(tiny_run, "-n", "--forceall", "--quiet", "rules", timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    planned = {
        line.split()[0]
        for line in (proc.stdout + proc.stderr).splitlines()
        if len(line.split()) == 2 and line.split()[1].isdigit()
    } - {"total"}
    assert {"train_model", "apply_best_model", "embed_frames"} <= planned
    timed = set(pd.read_csv(tiny_run / "reports" / "tables" / "runtime.csv")["rule"])
    # the summary reads the runtime table, so it cannot be timed in it
    assert planned - timed == {"all", "collect_benchmarks", "write_summary"}


def test_tiny_run_streams_the_acquisition_prompt_gate_as_offline(tiny_run):
    """The classifier and prompt thresholds that calibrate_uncertainty saved, loaded by the streaming
    safety loop with the trained model and pushed the test frames one by one (the pipeline's flow, embeddings, groups),
    scores every frame as the gate files do, gives it the offline level and names the prompt of its
    cause stage as offline (the tiny run's training subjects hold three causes)."""
    import h5py
    import numpy as np

    from ultrasodm.data.preprocess import open_cache
    from ultrasodm.hitl.prompts import NO_PROMPT, rules_of
    from ultrasodm.hitl.stream import HITLStream, load_gate
    from ultrasodm.models.registry import load_model
    from ultrasodm.uncertainty.gate import LEVEL_NAMES, gate_levels

    res = tiny_run / "results"
    unc = res / "uncertainty" / "ultrasodm"
    chosen = json.loads((unc / "estimators.json").read_text())["chosen"]
    with h5py.File(unc / "seed0" / "gate_test.h5") as f:
        offline = {k: f[f"scans/{k}/score_acquisition"][()] for k in f["scans"]}
    assert chosen != "acquisition"  # it reads simulator labels: it gates the prompts, not the poses
    # the run's prompt gate (hitl.prompts.gate: acquisition): thresholds and classifier as the stream loads them
    th, clf = load_gate(unc / "seed0" / "prompt_thresholds.json", unc / "acquisition.json")
    assert th.details["estimator"] == "acquisition"
    levels = {
        (k, t): LEVEL_NAMES[c] for k, v in offline.items() for t, c in enumerate(gate_levels(v, th.tau1, th.tau2))
    }
    # ... and the prompts evaluate_prompts gave (the learned ones, or the rules without a cause stage)
    pf = pd.read_csv(res / "hitl" / "prompts" / "ultrasodm" / "seed0" / "test_frames.csv", dtype={"key": str})
    prompts = {(k, int(t)): p for k, t, p in zip(pf["key"], pf["frame"], pf["prompt_gated"])}
    cfg = yaml.safe_load((tiny_run / "config" / "config.yaml").read_text())
    model, _ = load_model(res / "models" / "ultrasodm" / "seed0" / "model.pt")
    window = cfg["training"]["predict"].get("window") or cfg["training"]["curriculum"]["end"]
    with open_cache(res / "cache" / "test.h5") as cache:
        pixel_mm = (cache.S_model[0, 0], cache.S_model[1, 1])
        stream = HITLStream(
            model,
            th,
            window=int(window),
            k=0,
            pixel_mm=pixel_mm,
            classifier=clf,
            rules=rules_of(cfg["hitl"]["prompts"]),
        )
        with (
            h5py.File(res / "flow" / "test.h5") as fl,
            h5py.File(res / "embeddings" / "test.h5") as em,
            h5py.File(res / "groups" / "test.h5") as gr,
        ):
            for key in cache.keys:
                frames = cache.read(key, ("frames",))["frames"]
                flow = fl[f"scans/{key}/flow"][()].astype(np.float32)
                emb, grp = em[f"scans/{key}/embedding"][()], gr[f"scans/{key}/group"][()]
                stream.reset()
                out = [
                    stream.push(frames[t], flow=flow[t - 1] if t else None, embedding=emb[t], group=int(grp[t]))
                    for t in range(len(frames))
                ]
                np.testing.assert_allclose([o.score for o in out], offline[key], rtol=1e-9, atol=1e-12)
                assert [o.level for o in out[1:]] == [levels[(key, t)] for t in range(1, len(frames))]
                if prompts is not None:
                    got = [NO_PROMPT if o.prompt is None else o.prompt for o in out[1:]]
                    assert got == [prompts[(key, t)] for t in range(1, len(frames))]
