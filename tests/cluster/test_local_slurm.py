"""The cluster path, run for real: the tiny workflow config through a one-node SLURM cluster on this
machine (tests/cluster/local_slurm.sh) with the repo's SLURM profile fitted to the node
(tests/cluster/local_site.yaml), every rule one sbatch job.

The whole tiny DAG (over 50 jobs) is too slow through sbatch for the suite: every job starts its own
Snakemake and Python on two cores. The run builds the paper's accuracy tables instead (``TARGETS``:
Table 1, Table 2 and TUS-REC, written by make_tables from every variant's test metrics): the data
stage, the optical-flow and contrastive priors, and the training and evaluation of the tiny
variants, i.e. every rule the profile gives a GPU, and most it gives resources of their own, and
one benchmark (benchmark_metrics: its threads follow the run's cores). The HITL, apply and other
benchmark jobs are left out: they are jobs of the same kinds again. 29 jobs, 10-11 minutes on the
2-core development machine, the local tiny run that the workflow tests share (``tiny_run``)
included.

During that run one train_model job is cancelled with scancel (its rerun is the second run), and a
run on a corrupted dataset shows a job failing on the node. Skipped, with the reason, where SLURM
cannot run here (not root, slurm-wlm / munge not installed, the daemons do not start).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pandas as pd
import pytest
import yaml

from testkit.config import REPO, deep_merge, tiny_workflow_config
from testkit.workflow import job_counts, prepare_workdir, snakemake

pytestmark = pytest.mark.slow

HERE = Path(__file__).resolve().parent
CLUSTER = HERE / "local_slurm.sh"
SITE = HERE / "local_site.yaml"
PROFILE = REPO / "profiles" / "slurm" / "profile.yaml"
TABLES = ["table1.csv", "table2.csv", "tusrec.csv"]
# + one benchmark, whose threads follow the run's cores (the profile must set them, see there)
TARGETS = [f"reports/tables/{name}" for name in TABLES] + ["benchmarks/metrics_tusrec.json"]
CANCELLED_RULE = "train_model"  # long enough to be caught running; its rerun resumes from its checkpoint
CANCEL_AFTER = 5  # seconds it has run when it is cancelled
# the profile's `retries: 1` would resubmit a failed job within the run: the fault runs show the failure
NO_RETRY = ("--retries", "0")
# the cluster test runs when this is 1 (.ci/run sets it after the suite): it doubles the suite's time
OPT_IN = "ULTRASODM_SLURM_TESTS"


# --- the cluster and the profile -------------------------------------------------------------------


@pytest.fixture(scope="module")
def cluster():
    """The local cluster, up for this module (left running if it ran before), SLURM_CONF set."""
    if os.environ.get(OPT_IN) != "1":
        pytest.skip(f"opt-in, run by .ci/run (10-11 min here): {OPT_IN}=1 python3 -m pytest tests/cluster")
    if os.geteuid() != 0:
        pytest.skip("the local SLURM cluster needs root (slurmd starts the jobs)")
    missing = [tool for tool in ("sbatch", "slurmctld", "slurmd", "munged") if shutil.which(tool) is None]
    if missing:
        pytest.skip(f"SLURM is not installed ({', '.join(missing)} missing; setup.sh installs slurm-wlm and munge)")
    was_running = subprocess.run([CLUSTER, "status"], capture_output=True).returncode == 0
    up = subprocess.run([CLUSTER, "up"], capture_output=True, text=True, timeout=180)
    if up.returncode != 0:
        pytest.skip(f"the local SLURM cluster did not start: {(up.stderr.strip().splitlines() or ['?'])[-1]}")
    patch = pytest.MonkeyPatch()
    # every subprocess (sbatch, squeue, scontrol, the plugin, the jobs) finds the cluster through it
    patch.setenv("SLURM_CONF", re.search(r"SLURM_CONF=(\S+)", up.stdout).group(1))
    yield
    patch.undo()
    if not was_running:
        subprocess.run([CLUSTER, "down"], capture_output=True, timeout=120)


def fitted_profile() -> dict:
    """profiles/slurm/profile.yaml as the local node can run it (local_site.yaml says how)."""
    profile = yaml.safe_load(PROFILE.read_text())
    site = yaml.safe_load(SITE.read_text())
    cpus, divisor = site["node"]["cpus"], site["node"]["mem_divisor"]
    profile["set-threads"] = {rule: min(n, cpus) for rule, n in profile["set-threads"].items()}
    for resources in [profile["default-resources"], *profile["set-resources"].values()]:
        if "mem_mb" in resources:
            resources["mem_mb"] //= divisor
    return deep_merge(profile, site["profile"])


@pytest.fixture(scope="module")
def profile(tmp_path_factory) -> SimpleNamespace:
    folder = tmp_path_factory.mktemp("slurm_profile")
    content = fitted_profile()
    (folder / "profile.yaml").write_text(yaml.safe_dump(content, sort_keys=False))
    return SimpleNamespace(dir=folder, content=content, args=["--profile", str(folder), "--executor", "slurm"])


# --- what slurmctld knows of the jobs --------------------------------------------------------------


def slurm_jobs(workdir: Path) -> list[dict[str, str]]:
    """Every job slurmctld knows that ran in ``workdir`` (MinJobAge keeps finished ones), by id."""
    out = subprocess.run(["scontrol", "-o", "show", "job"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 or "No jobs" in out.stdout + out.stderr, out.stderr
    jobs = [dict(re.findall(r"([\w/:]+)=(\S*)", line)) for line in out.stdout.splitlines()]
    return sorted((j for j in jobs if j.get("WorkDir") == str(workdir)), key=lambda j: int(j["JobId"]))


def rule_of(job: dict[str, str]) -> str:
    """The plugin comments every job `rule_<name>[_wildcards_<values>]`."""
    return re.match(r"rule_(\w+?)(?:_wildcards_.*)?$", job["Comment"]).group(1)


def seconds(duration: str) -> int:
    """A SLURM duration ([days-]hours:minutes:seconds, e.g. TimeLimit, RunTime) in seconds."""
    days, _, hms = duration.rpartition("-")
    h, m, s = (int(x) for x in hms.split(":"))
    return ((int(days or 0) * 24 + h) * 60 + m) * 60 + s


def minutes(limit: str) -> int:
    return seconds(limit) // 60


def megabytes(memory: str) -> int:
    value, unit = re.match(r"([\d.]+)([MGT])", memory).groups()
    return round(float(value) * {"M": 1, "G": 1024, "T": 1024**2}[unit])


def own_threads(dry_run: str) -> dict[str, int]:
    """rule -> the `threads:` of its jobs in a dry run without the profile (Snakemake prints only
    those above 1)."""
    out, rule = {}, None
    for line in dry_run.splitlines():
        if m := re.match(r"^\s*(?:local)?rule (\w+):$", line):
            rule = m.group(1)
        elif (m := re.match(r"^\s*threads: (\d+)$", line)) and rule:
            out[rule] = int(m.group(1))
    return out


# --- the runs --------------------------------------------------------------------------------------


def snakemake_cmd(workdir: Path, *args: str) -> list[str]:
    """testkit.workflow.snakemake's command, for a run watched while it goes."""
    snakefile, config = str(REPO / "Snakefile"), str(workdir / "config" / "config.yaml")
    return [sys.executable, "-m", "snakemake", "--snakefile", snakefile, "--directory", str(workdir)] + [
        "--configfile",
        config,
        *args,
    ]


def cancel_first_running(workdir: Path, proc: subprocess.Popen, rule: str, timeout: float = 600) -> str:
    """scancel the first job of ``rule`` seen running in ``workdir`` for ``CANCEL_AFTER`` seconds
    (its rule script has started: a tiny train_model job runs ~15 s); its id."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        for job in slurm_jobs(workdir):
            if rule_of(job) == rule and job["JobState"] == "RUNNING" and seconds(job["RunTime"]) >= CANCEL_AFTER:
                subprocess.run(["scancel", job["JobId"]], check=True, timeout=60)
                return job["JobId"]
        time.sleep(0.5)
    raise AssertionError(f"no {rule} job was seen running")


def outputs(workdir: Path) -> dict[str, float]:
    """Every file under results/ and reports/ -> its mtime."""
    return {
        str(p.relative_to(workdir)): p.stat().st_mtime
        for top in ("results", "reports")
        for p in (workdir / top).rglob("*")
        if p.is_file()
    }


@pytest.fixture(scope="module")
def slurm_run(cluster, profile, tmp_path_factory) -> SimpleNamespace:
    """The TARGETS of the tiny config through SLURM: a first run in which one train_model job is
    cancelled while it runs, then the rerun that finishes the workflow."""
    workdir = prepare_workdir(tmp_path_factory.mktemp("slurm_run"), tiny_workflow_config())
    # the plan without the profile: the jobs, and the rules' own threads (a --cores that caps none)
    plan = snakemake(workdir, "-n", "--cores", "64", *TARGETS, timeout=300)
    assert plan.returncode == 0, plan.stderr[-3000:]
    log = workdir / "first_run.log"
    with log.open("w") as out:
        proc = subprocess.Popen(
            snakemake_cmd(workdir, *profile.args, *NO_RETRY, *TARGETS), cwd=workdir, stdout=out, stderr=out
        )
        try:
            cancelled = cancel_first_running(workdir, proc, CANCELLED_RULE)
            proc.wait(timeout=900)
        finally:
            proc.kill()
    first_jobs = slurm_jobs(workdir)
    after_first = outputs(workdir)
    rerun = snakemake(workdir, *profile.args, *TARGETS, timeout=900)
    (workdir / "rerun.log").write_text(rerun.stdout + rerun.stderr)
    return SimpleNamespace(
        workdir=workdir,
        counts=job_counts(plan.stdout + plan.stderr),
        threads=own_threads(plan.stdout + plan.stderr),
        first_rc=proc.returncode,
        first_log=log.read_text(),
        cancelled=cancelled,
        first_jobs=first_jobs,
        after_first=after_first,
        rerun=rerun,
        rerun_jobs=[j for j in slurm_jobs(workdir) if j["JobId"] not in {f["JobId"] for f in first_jobs}],
    )


# --- the checks --------------------------------------------------------------------------------------


def test_every_job_ran_as_its_own_sbatch_job(slurm_run):
    assert slurm_run.rerun.returncode == 0, slurm_run.rerun.stderr[-3000:]
    done = [j for j in slurm_run.first_jobs + slurm_run.rerun_jobs if j["JobState"] == "COMPLETED"]
    ran: dict[str, int] = {}
    for job in done:
        ran[rule_of(job)] = ran.get(rule_of(job), 0) + 1
    assert ran == slurm_run.counts, "every planned job ran once, through SLURM"
    assert all(j["Partition"] == "local" and j["ExitCode"] == "0:0" for j in done)


def test_tables_equal_those_of_the_local_run(slurm_run, tiny_run):
    """Equal up to float rounding: on SLURM the jobs run with the profile's threads (2, the node's
    CPUs), locally with one, which changes torch's summation order (relative 4e-8 measured)."""
    for name in TABLES:
        on_slurm = pd.read_csv(slurm_run.workdir / "reports" / "tables" / name)
        local = pd.read_csv(tiny_run / "reports" / "tables" / name)
        assert len(on_slurm) > 0
        pd.testing.assert_frame_equal(on_slurm, local, check_exact=False, rtol=1e-6, obj=name)


def test_cancelled_job_fails_the_run_and_the_rerun_redoes_only_it(slurm_run):
    state = {j["JobId"]: j["JobState"] for j in slurm_run.first_jobs}
    assert state[slurm_run.cancelled] == "CANCELLED"
    assert slurm_run.first_rc != 0
    assert f"Error in rule {CANCELLED_RULE}" in slurm_run.first_log
    assert f"SLURM-job '{slurm_run.cancelled}' failed, SLURM status is: 'CANCELLED'" in slurm_run.first_log
    # the rerun submits the cancelled job and what waited for it, nothing that had completed
    cancelled = next(j for j in slurm_run.first_jobs if j["JobId"] == slurm_run.cancelled)
    variant = re.search(r"_wildcards_([^_]+)", cancelled["Comment"]).group(1)
    rerun = sorted(j["Comment"] for j in slurm_run.rerun_jobs)
    waited = [c for c in rerun if c not in (cancelled["Comment"], "rule_make_tables")]
    assert len(rerun) == 3 and cancelled["Comment"] in rerun and "rule_make_tables" in rerun, rerun
    # the variant's evaluation: evaluate_model, or evaluate_model_seeds_<...> for a variant with seeds of its own
    assert re.fullmatch(rf"rule_evaluate_model\w*_wildcards_{variant}", waited[0]), rerun
    # ... and leaves the first run's files as they were, but for the MLflow store (every tracked job
    # writes to it) and the cancelled training's folder (its checkpoint is what the rerun resumes)
    kept = {
        p: t
        for p, t in slurm_run.after_first.items()
        if not p.startswith(("results/mlflow/", f"results/models/{variant}/"))
    }
    changed = [p for p, t in kept.items() if (slurm_run.workdir / p).stat().st_mtime != t]
    assert kept and changed == [], f"the rerun rewrote outputs of the first run: {changed}"


def test_jobs_ask_for_the_resources_of_the_profile(slurm_run, profile):
    content = profile.content
    defaults = content["default-resources"]
    for job in slurm_run.first_jobs + slurm_run.rerun_jobs:
        rule = rule_of(job)
        wanted = {**defaults, **content["set-resources"].get(rule, {})}
        threads = content["set-threads"].get(rule, slurm_run.threads.get(rule, 1))
        assert int(job["CPUs/Task"]) == threads, (rule, job["CPUs/Task"], threads)
        assert megabytes(job["MinMemoryNode"]) == wanted["mem_mb"], (rule, job["MinMemoryNode"])
        assert minutes(job["TimeLimit"]) == wanted["runtime"], (rule, job["TimeLimit"])
        gpus = job.get("TresPerJob", "")
        assert gpus == ("gres:gpu:1" if wanted.get("gpu") else ""), (rule, gpus)
    # every GPU rule of the profile that this workflow has is in the run, and only they got a GPU
    # (the profile also sizes the evaluate rule of a seed list that the tiny config does not have)
    on_gpu = {rule_of(j) for j in slurm_run.first_jobs if j.get("TresPerJob")}
    gpu_rules = {rule for rule, res in content["set-resources"].items() if res.get("gpu")}
    assert on_gpu <= gpu_rules, on_gpu - gpu_rules
    absent = gpu_rules - on_gpu
    assert all(re.fullmatch(r"evaluate_model_seeds_\w+", rule) for rule in absent), absent


def test_job_failing_on_the_node_stops_the_run_with_its_error(slurm_run, profile, tmp_path):
    """A corrupted scan file in the dataset: validate_dataset, the first rule that reads it, fails
    on the node with its one-line error in its log; nothing after it runs, nothing is half-written."""
    workdir = prepare_workdir(tmp_path, tiny_workflow_config())
    data = Path("results") / "data" / "synthetic"
    shutil.copytree(slurm_run.workdir / data, workdir / data)  # simulate_dataset's output, as it left it
    bad = sorted((workdir / data / "frames_transfs").rglob("*.h5"))[0]
    bad.write_bytes(b"not an HDF5 file\n" * 64)
    before = outputs(workdir)
    proc = snakemake(workdir, *profile.args, *NO_RETRY, "results/cache/train.h5", timeout=600)
    assert proc.returncode != 0
    out = proc.stdout + proc.stderr
    assert "Error in rule validate_dataset" in out and "SLURM status is: 'FAILED'" in out
    log = (workdir / "logs" / "validation" / "report.log").read_text().strip().splitlines()
    assert len(log) == 1 and bad.name in log[0], log
    assert outputs(workdir) == before, "a job wrote or removed results"
    assert [rule_of(j) for j in slurm_jobs(workdir)] == ["validate_dataset"]
    assert slurm_jobs(workdir)[0]["JobState"] == "FAILED"
