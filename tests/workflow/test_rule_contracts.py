"""A job's contract is its rule: it reads only the config keys its rule's params declare, so what
reruns a job and what it reads are the same thing (ultrasodm.core.config_contract)."""

from __future__ import annotations

import json
import re

import yaml

from testkit.config import REPO
from testkit.workflow import snakemake
from ultrasodm.core.config_contract import reads_key, uncovered_reads

SCRIPTS = REPO / "workflow" / "scripts"


def recorded_jobs(tiny_run) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((tiny_run / "config_reads").glob("*.json"))]


def test_no_rule_script_hands_its_job_the_whole_config():
    offenders = [p.name for p in SCRIPTS.glob("*.py") if re.search(r"\b(smk|snakemake)\.config\b", p.read_text())]
    assert not offenders, f"scripts reading snakemake.config instead of their params: {offenders}"


def test_every_job_reads_only_the_config_its_rule_declares(tiny_run):
    jobs = recorded_jobs(tiny_run)
    scripts = {p.stem for p in SCRIPTS.glob("*.py") if "job_config(smk)" in p.read_text()}
    recorded = {job["rule"] for job in jobs}
    # every script that reads the config ran (evaluate_model's rules are named after their seed list)
    assert scripts <= {re.sub(r"_seeds(_\d+)+$", "", rule) for rule in recorded}, scripts
    assert {"train_model", "apply_best_model", "calibrate_uncertainty", "reacquire_critical"} <= recorded
    for job in jobs:
        assert job["declared"], job["rule"]
        assert any(job["reads"]), job["rule"]  # the recording works: each of these jobs reads keys
        assert uncovered_reads(job["reads"], job["declared"]) == [], (job["rule"], job["declared"])


def scheduled(proc) -> dict[str, dict]:
    """Rule -> {"reason", "outputs"} of the jobs a dry run schedules (but `all`)."""
    assert proc.returncode == 0, proc.stderr[-3000:]
    jobs: dict[str, dict] = {}
    for block in (proc.stdout + proc.stderr).split("\n\n"):
        rule, reason = re.search(r"^\s*(?:local)?rule (\w+):", block, re.M), re.search(r"reason: (.*)", block)
        if rule and reason and rule.group(1) != "all":
            outputs = re.search(r"^\s*output: (.*)$", block, re.M)
            job = jobs.setdefault(rule.group(1), {"reasons": [], "outputs": []})
            job["reasons"].append(reason.group(1))
            job["outputs"] += outputs.group(1).split(", ") if outputs else []
    return jobs


def test_changing_a_key_reruns_exactly_the_jobs_that_read_it(tiny_run, tmp_path):
    """The prediction stride: read by the jobs that predict scans, not by training.

    A dry run gives one reason per job, and an upstream rerun hides a changed param, so the jobs the
    change reruns are then planned again with only their own rule allowed (``--allowed-rules``,
    their outputs as targets): each reader's for a changed param, the other rules' for none."""
    key = "training.predict.stride"
    cfg = yaml.safe_load((tiny_run / "config" / "config.yaml").read_text())
    cfg["training"]["predict"]["stride"] = int(cfg["training"]["predict"]["stride"]) + 1
    changed = tmp_path / "config.yaml"
    changed.write_text(yaml.safe_dump(cfg, sort_keys=False))

    def plan(*args):
        return scheduled(snakemake(tiny_run, "-n", "--nolock", "--configfile", str(changed), *args))

    readers = {job["rule"] for job in recorded_jobs(tiny_run) if reads_key(job["reads"], job["declared"], key)}
    assert {"evaluate_model", "predict_uncertainty", "apply_best_model"} <= readers and "train_model" not in readers
    everything = plan()
    assert readers <= set(everything) and "train_model" not in everything
    for rule in sorted(readers):
        alone = plan("--allowed-rules", rule, "--", *everything[rule]["outputs"])
        assert alone and all("Params have changed" in r for r in alone[rule]["reasons"]), (rule, alone)
    others = sorted(set(everything) - readers)
    assert others  # the readers' downstream jobs
    targets = [path for rule in others for path in everything[rule]["outputs"]]
    assert plan("--allowed-rules", *others, "--", *targets) == {}
