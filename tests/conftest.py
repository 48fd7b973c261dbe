"""Shared test set-up.

- every test runs on one thread, so the suite behaves the same on 2 cores;
- ``tiny_run``: one tiny end-to-end run of the whole workflow (session scope), which the workflow,
  report and MLflow tests inspect instead of each running their own.
"""

from __future__ import annotations

import pytest

from ultrasodm.core.utils import set_threads


@pytest.fixture(autouse=True, scope="session")
def _one_thread():
    set_threads(1)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """Directory of a finished tiny run of `rule all` (fails the dependent tests if the run fails).
    Every job records the config keys it read under ``config_reads/`` (ultrasodm.core.rulekit)."""
    from testkit.config import tiny_workflow_config
    from testkit.workflow import prepare_workdir, snakemake
    from ultrasodm.core.rulekit import RECORD_READS_ENV

    workdir = prepare_workdir(tmp_path_factory.mktemp("tiny_run"), tiny_workflow_config())
    reads = {RECORD_READS_ENV: str(workdir / "config_reads")}
    proc = snakemake(workdir, "--cores", "2", "--quiet", "progress", env=reads)
    (workdir / "snakemake.stdout").write_text(proc.stdout)
    (workdir / "snakemake.stderr").write_text(proc.stderr)
    if proc.returncode != 0:
        pytest.fail(f"tiny workflow run failed (rc={proc.returncode}):\n{proc.stderr[-6000:]}")
    return workdir
