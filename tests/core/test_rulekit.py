"""The frame of every rule script (ultrasodm.core.rulekit): log redirection, threads, one-line
errors; run as Snakemake runs a script, in a fresh process."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

from testkit.config import REPO

SCRIPT = """
import types
snakemake = types.SimpleNamespace(log=[{log!r}], threads=3)
from ultrasodm.core.rulekit import rule_job, step

with rule_job(snakemake) as smk:
    import os
    print("hello from the job", smk.threads, os.environ["OMP_NUM_THREADS"])
    with step("first"):
        pass
{body}
"""


def _run(tmp_path: Path, body: str) -> tuple[subprocess.CompletedProcess, str]:
    log = tmp_path / "job.log"
    code = SCRIPT.format(log=str(log), body=textwrap.indent(textwrap.dedent(body), "    "))
    env = {"PYTHONPATH": f"{REPO / 'src'}:{REPO / 'tests'}", "PATH": "/usr/bin:/bin"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    return proc, log.read_text()


def test_output_goes_to_the_log_and_threads_are_set(tmp_path):
    proc, log = _run(tmp_path, "pass")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "" and proc.stderr == ""
    assert "hello from the job 3 3" in log
    assert "step first ..." in log and "step first: 0.0 s" in log


def test_a_data_error_is_one_line_and_exit_status_1(tmp_path):
    proc, log = _run(
        tmp_path,
        """
        from ultrasodm.core.errors import DataError
        raise DataError("scan 003/x.h5: tforms has 311 rows, frames has 312")
        """,
    )
    assert proc.returncode == 1
    assert log.strip().splitlines()[-1] == "scan 003/x.h5: tforms has 311 rows, frames has 312"
    assert "Traceback" not in log


def test_any_other_error_keeps_its_traceback_in_the_log(tmp_path):
    proc, log = _run(tmp_path, "raise RuntimeError('a bug')")
    assert proc.returncode == 1
    assert "Traceback" in log and "RuntimeError: a bug" in log
