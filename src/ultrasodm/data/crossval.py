"""Cross-validation over the subject folds (``split.cross_validate``), as the TUS-REC baselines
evaluate: every fold takes the test role in turn.

The configured split names one fold of each role layout (tusrec2024.yaml: folds 0-2 train, 3
validation, 4 test). Fold ``k``'s run shifts every role by the same number of folds, modulo
``n_folds``, so that fold ``k`` is the test fold and the role sizes stay those configured: with
five folds, the run of fold 0 trains on 1-3, validates on 4 and tests on 0. Each run is the
configured workflow with only its split changed (``fold_config``); rules/crossval.smk runs it as a
Snakemake module under ``results/crossval/fold<k>/``. The configured test fold's run is the
workflow's own.
"""

from __future__ import annotations

import copy
from typing import Any, Mapping

from ultrasodm.core.errors import ConfigError

ROLES = ("train_folds", "val_folds", "test_folds")


def _check(split_cfg: Mapping[str, Any]) -> int:
    """The configured test fold; a ConfigError where the split cannot rotate."""
    if split_cfg.get("test_subjects") != "folds":
        raise ConfigError(
            "split.cross_validate: the test role must be a fold (split.test_subjects: folds), "
            f"got test_subjects: {split_cfg.get('test_subjects')!r}"
        )
    tests = list(split_cfg.get("test_folds") or [])
    if len(tests) != 1:
        raise ConfigError(f"split.cross_validate: needs exactly one test fold (split.test_folds), got {tests}")
    return int(tests[0])


def crossval_folds(split_cfg: Mapping[str, Any]) -> list[int]:
    """The folds that take the test role in turn: ``split.cross_validate_folds``, or every fold."""
    _check(split_cfg)
    n = int(split_cfg["n_folds"])
    chosen = split_cfg.get("cross_validate_folds")
    folds = list(range(n)) if chosen is None else [int(k) for k in chosen]
    bad = [k for k in folds if not 0 <= k < n]
    if bad or len(set(folds)) != len(folds) or not folds:
        raise ConfigError(
            f"split.cross_validate_folds: {chosen} must be distinct folds among 0..{n - 1} (split.n_folds: {n})"
        )
    return folds


def rotate_split(split_cfg: Mapping[str, Any], test_fold: int) -> dict:
    """The split section of fold ``test_fold``'s run: every role shifted so that ``test_fold`` is
    the test fold; cross-validation off (a fold's run is one run)."""
    shift = int(test_fold) - _check(split_cfg)
    n = int(split_cfg["n_folds"])
    out = copy.deepcopy(dict(split_cfg))
    for role in ROLES:
        out[role] = [(int(k) + shift) % n for k in split_cfg.get(role) or []]
    out["cross_validate"] = False
    out["cross_validate_folds"] = None
    return out


def fold_name(test_fold: int) -> str:
    """``fold<k>``: the folder under results/crossval/ and the suffix of its MLflow experiment."""
    return f"fold{int(test_fold)}"


def fold_config(config: Mapping[str, Any], test_fold: int) -> dict:
    """The config of fold ``test_fold``'s run: ``config`` with its split rotated and its own MLflow
    experiment (``<experiment>-crossval-fold<k>``): an evaluation job logs to the newest training
    run of its (variant, seed) in its experiment, so the folds must not share one."""
    out = copy.deepcopy(dict(config))
    out["split"] = rotate_split(config["split"], test_fold)
    if out.get("tracking"):
        out["tracking"]["experiment"] = f"{config['tracking']['experiment']}-crossval-{fold_name(test_fold)}"
    return out


def fold_configs(config: Mapping[str, Any]) -> dict[str, dict | None]:
    """``{"fold<k>": config of that run}`` for every fold of ``crossval_folds``, None for the
    configured test fold: the workflow's own run is that fold's run, so it is not run twice. Empty
    when ``split.cross_validate`` is off."""
    split_cfg = config["split"]
    if not split_cfg.get("cross_validate"):
        return {}
    configured = _check(split_cfg)
    return {fold_name(k): None if k == configured else fold_config(config, k) for k in crossval_folds(split_cfg)}
