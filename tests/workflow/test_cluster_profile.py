"""The SLURM profile plans the default DAG (a dry run through the SLURM executor plugin; no cluster
needed) and names only rules that exist. About 15 s: two dry runs of the whole workflow."""

import re

import pytest
import yaml

from testkit.config import REPO
from testkit.workflow import job_counts, prepare_workdir, snakemake

PROFILE = REPO / "profiles" / "slurm" / "profile.yaml"


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A working directory of its own with the default config: the dry runs plan the whole DAG
    whatever the checkout holds (a finished run, a half-finished one, or none)."""
    cfg = yaml.safe_load((REPO / "config" / "config.yaml").read_text())
    return prepare_workdir(tmp_path_factory.mktemp("slurm_dag"), cfg)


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
def local_plan(workdir) -> str:
    res = snakemake(workdir, "-n", timeout=300)
    if res.returncode != 0:
        lines = (res.stdout + res.stderr).splitlines()
        why = next((ln for ln in lines if re.search(r"Error|Exception", ln)), lines[-1] if lines else "?")
        pytest.skip(f"the default DAG does not plan locally yet, so the SLURM plan cannot be checked: {why.strip()}")
    return res.stdout


@pytest.fixture(scope="module")
def slurm_plan(workdir, local_plan) -> str:
    res = snakemake(workdir, "--profile", str(PROFILE.parent), "--executor", "slurm", "-n", timeout=300)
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


def test_profile_names_only_rules_of_the_workflow(workdir, local_plan):
    res = snakemake(workdir, "--list-rules", timeout=300)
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


def test_profile_sets_the_threads_of_every_rule_sized_by_the_run(workdir, local_plan):
    """A rule with `threads: workflow.cores` (the benchmarks) gets 1 thread in the submitting
    Snakemake, which has no --cores, but every core of the node in the job's own Snakemake, whose
    srun then asks for more CPUs than sbatch did and fails: the profile must set their threads."""
    res = snakemake(workdir, "-n", "--cores", "7", timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    sized, rule = set(), None
    for line in res.stdout.splitlines():
        if m := re.match(r"^(?:local)?rule (\w+):$", line.strip()):
            rule = m.group(1)
        elif line.strip() == "threads: 7" and rule:
            sized.add(rule)
    assert sized, "no rule takes every core of the run: the check no longer sees the benchmarks"
    profile = yaml.safe_load(PROFILE.read_text())
    assert sized <= set(profile["set-threads"]), f"set-threads misses {sorted(sized - set(profile['set-threads']))}"
