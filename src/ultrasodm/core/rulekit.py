"""The one frame of every rule script (``workflow/scripts/*.py``): log, threads, one-line errors.

A rule script is a few lines inside ``rule_job``::

    from ultrasodm.core.rulekit import rule_job

    with rule_job(snakemake) as smk:
        from ultrasodm.priors.flow import precompute_flow  # imported after the log is set up

        precompute_flow(smk.input.cache, smk.output.flow, smk.params.flow, smk.output.throughput)

``rule_job`` sends the script's stderr and stdout to the rule's ``log:`` file (so warnings of the
package imports land there too: import inside the block), limits torch / OpenCV / OpenMP to the
rule's ``threads`` (``ultrasodm.core.utils.set_threads``), and turns a ``DataError`` or
``ConfigError`` into its one-line message and exit status 1 (no traceback: the message names the
file and the problem). Any other exception keeps its traceback, in the log.

A job's config is what its rule declares (``core.config_contract``): the rule's
``params: config=declare(...)`` (``rules/common.smk``) holds the declared paths and their values, and
``job_config(smk)`` hands the job those values and nothing else. With
``ULTRASODM_RECORD_CONFIG_READS=<dir>`` set, each job also writes the key paths it read and those
its rule declared to ``<dir>/<rule>-<pid>.json`` (the tiny workflow test checks the one covers the
other).

A job that runs several steps of the pipeline in one process (to pay the Python / torch / MLflow
start-up once) names each with ``step``, so its log shows where the time went.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from pathlib import Path
from typing import Any, Iterator

from ultrasodm.core.config_contract import TrackedConfig
from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.core.utils import set_threads, write_json

ONE_LINE_ERRORS = (DataError, ConfigError)
RECORD_READS_ENV = "ULTRASODM_RECORD_CONFIG_READS"


class rule_job(contextlib.AbstractContextManager):
    """Context manager of a rule script; yields the ``snakemake`` object it was given."""

    def __init__(self, smk: Any):
        self.smk = smk

    def __enter__(self) -> Any:
        log = list(getattr(self.smk, "log", None) or [])
        if log:
            # Left open for the process's life: the interpreter writes an uncaught traceback to
            # sys.stderr after this block has exited. Line-buffered, so a killed job's log is current.
            stream = open(log[0], "w", buffering=1)
            sys.stderr = sys.stdout = stream
        set_threads(int(getattr(self.smk, "threads", 1) or 1))
        return self.smk

    def __exit__(self, exc_type, exc, tb) -> bool:
        _write_reads(self.smk)
        if exc_type is not None and issubclass(exc_type, ONE_LINE_ERRORS):
            print(exc, file=sys.stderr)
            sys.stderr.flush()
            raise SystemExit(1)
        return False


@contextlib.contextmanager
def step(name: str) -> Iterator[None]:
    """Log one named step of a job: ``step NAME ...`` before, ``step NAME: X.X s`` after."""
    print(f"step {name} ...", file=sys.stderr)
    start = time.perf_counter()
    yield
    print(f"step {name}: {time.perf_counter() - start:.1f} s", file=sys.stderr)


def job_config(smk: Any) -> dict:
    """The config its rule declares (``params.config`` of ``declare(...)``), for the job to read.

    Only the declared paths are in it, so a job cannot depend on a key that does not rerun it.
    """
    contract = getattr(smk.params, "config", None)
    if not isinstance(contract, dict) or set(contract) != {"paths", "values"}:
        raise ConfigError(f"rule {smk.rule}: its job reads the config, so its params need config=declare(...)")
    if not os.environ.get(RECORD_READS_ENV):
        return contract["values"]
    reads = _recorded(smk)
    reads["declared"] = list(contract["paths"])
    return TrackedConfig(contract["values"], reads["reads"].add)


def _recorded(smk: Any) -> dict:
    if not hasattr(smk, "_config_reads"):
        smk._config_reads = {"declared": [], "reads": set()}
    return smk._config_reads


def _write_reads(smk: Any) -> None:
    directory = os.environ.get(RECORD_READS_ENV)
    if not directory or not hasattr(smk, "_config_reads"):
        return
    reads = smk._config_reads
    path = Path(directory) / f"{smk.rule}-{os.getpid()}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, {"rule": smk.rule, "declared": reads["declared"], "reads": sorted(reads["reads"])})
