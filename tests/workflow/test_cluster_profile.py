"""The SLURM profile plans the default DAG (a dry run through the SLURM executor plugin; no cluster
needed) and names only rules that exist. About 15 s: two dry runs of the whole workflow."""

import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
PROFILE = REPO / "profiles" / "slurm" / "profile.yaml"
SNAKEMAKE = [sys.executable, "-m", "snakemake"]


def _snakemake(*args: str) -> subprocess.CompletedProcess:
    # --nolock: a dry run must not trip over (or block) a real run in the same directory.
    return subprocess.run([*SNAKEMAKE, "--nolock", *args], cwd=REPO, capture_output=True, text=True, timeout=300)


def job_counts(dry_run_output: str) -> dict[str, int]:
    """The 'Job stats' table of a dry run: rule -> number of jobs."""
    counts, in_table = {}, False
    for line in dry_run_output.splitlines():
        if line.startswith("Job stats:"):
            in_table, counts = True, {}
            continue
        if in_table:
            m = re.match(r"^(\w+)\s+(\d+)$", line.strip())
            if m and m.group(1) != "total":
                counts[m.group(1)] = int(m.group(2))
            elif line.strip().startswith("total"):
                in_table = False
    return counts


def job_resources(dry_run_output: str) -> dict[str, list[dict[str, str]]]:
    """rule -> the 'resources:' of each of its jobs in a dry run."""
    out: dict[str, list[dict[str, str]]] = {}
    rule = None
    for line in dry_run_output.splitlines():
        m = re.match(r"^(?:local)?rule (\w+):$", line.strip())
        if m:
            rule = m.group(1)
            continue
        if rule and line.strip().startswith("resources:"):
            pairs = line.split("resources:", 1)[1].split(",")
            out.setdefault(rule, []).append(dict(p.strip().split("=", 1) for p in pairs if "=" in p))
            rule = None
    return out


@pytest.fixture(scope="module")
def local_plan() -> str:
    res = _snakemake("-n")
    if res.returncode != 0:
        lines = (res.stdout + res.stderr).splitlines()
        why = next((ln for ln in lines if re.search(r"Error|Exception", ln)), lines[-1] if lines else "?")
        pytest.skip(f"the default DAG does not plan locally yet, so the SLURM plan cannot be checked: {why.strip()}")
    return res.stdout


@pytest.fixture(scope="module")
def slurm_plan(local_plan) -> str:
    res = _snakemake("--profile", "profiles/slurm", "--executor", "slurm", "-n")
    assert res.returncode == 0, res.stderr[-3000:]
    return res.stdout


def test_slurm_profile_plans_the_same_default_dag(local_plan, slurm_plan):
    local = job_counts(local_plan)
    assert local, "no job stats in the local dry run"
    assert job_counts(slurm_plan) == local


def test_slurm_profile_sets_its_per_rule_resources(slurm_plan):
    profile = yaml.safe_load(PROFILE.read_text())
    planned = job_resources(slurm_plan)
    checked = 0
    for rule, wanted in profile["set-resources"].items():
        for resources in planned.get(rule, []):
            for key, value in wanted.items():
                assert resources.get(key) == str(value), f"{rule}: {key}={resources.get(key)}, profile says {value}"
            checked += 1
    assert checked > 0, "no job of a rule named in set-resources is in the default DAG"
    # training is the one rule that must get a GPU on the cluster
    assert all(r.get("gpu") == "1" for r in planned["train_model"])


def test_profile_names_only_rules_of_the_workflow(local_plan):
    res = _snakemake("--list-rules")
    assert res.returncode == 0, res.stderr[-2000:]
    rules = set(res.stdout.split())
    profile = yaml.safe_load(PROFILE.read_text())
    named = set(profile["set-resources"]) | set(profile["set-threads"])
    assert named <= rules, f"profile names rules the workflow does not have: {sorted(named - rules)}"


def test_profile_keeps_site_settings_out():
    # Partition and account are the user's: they must not be set (only shown commented out).
    profile = yaml.safe_load(PROFILE.read_text())
    assert profile["executor"] == "slurm"
    settings = [profile.get("default-resources", {})] + list(profile["set-resources"].values())
    for resources in settings:
        assert not {"slurm_partition", "slurm_account"} & set(resources)
    text = PROFILE.read_text()
    assert "# slurm_partition:" in text and "# slurm_account:" in text
