"""Subject-level split into folds, reproducing the TUS-REC2024 baseline.

The baseline (``Dataset.partition_by_ratio`` in the challenge's ``utils/loader.py``) sorts the
subject folders, shuffles their *positions* with ``random.Random(4).shuffle``, and cuts the shuffled
list into consecutive folds of ``int(n / n_folds)`` subjects, the remainder going one each to the
first folds. With the 50 training subjects 000..049 that gives fold 4 = subjects 1, 4, 5, 6, 9, 15,
19, 25, 30, 46 (tested). Folds 0-2 train, 3 validation, 4 test by default. Scans and frames never
cross folds: the split is by subject.

With ``test_subjects`` given (``split.test_subjects: held_out``: the subjects the simulator rendered
from ``simulate.test_seed``), the test split is exactly those subjects, no fold holds them, and the
folds are cut from the other subjects: a test set that no choice made on the folds has seen.
"""

from __future__ import annotations

import random
from typing import Sequence

from ultrasodm.core.errors import ConfigError
from ultrasodm.core.utils import write_json

SPLIT_NAMES = ("train", "val", "test")


def make_folds(subjects: Sequence[str], n_folds: int = 5, seed: int = 4) -> list[list[str]]:
    """Shuffle the sorted subjects with ``random.Random(seed)`` and cut into ``n_folds`` folds
    (sizes differ by at most one; earlier folds are the larger). Each fold is returned sorted."""
    subjects = sorted(subjects)
    if len(set(subjects)) != len(subjects):
        raise ValueError("subjects must be unique")
    if n_folds < 1 or len(subjects) < n_folds:
        raise ConfigError(f"split.n_folds: {n_folds} folds need at least {n_folds} subjects, found {len(subjects)}")
    sizes = [len(subjects) // n_folds] * n_folds
    for k in range(len(subjects) - sum(sizes)):
        sizes[k] += 1
    order = list(range(len(subjects)))
    random.Random(seed).shuffle(order)  # positions, as the baseline does, not the names
    folds, start = [], 0
    for size in sizes:
        folds.append(sorted(subjects[i] for i in order[start : start + size]))
        start += size
    return folds


def split_subjects(
    subjects: Sequence[str],
    n_folds: int = 5,
    seed: int = 4,
    train_folds: Sequence[int] = (0, 1, 2),
    val_folds: Sequence[int] = (3,),
    test_folds: Sequence[int] = (4,),
    test_subjects: Sequence[str] | None = None,
) -> dict:
    """``{"train": [...], "val": [...], "test": [...], "folds": [[...], ...], "seed", "n_folds"}``;
    with ``test_subjects``, test is those subjects and the folds are cut from the others."""
    chosen = {"train": list(train_folds), "val": list(val_folds), "test": list(test_folds)}
    if test_subjects is not None:
        held_out = sorted(test_subjects)
        missing = sorted(set(held_out) - set(subjects))
        if not held_out or missing:
            raise ConfigError(f"split.test_subjects: held-out subjects {missing or held_out} are not in the dataset")
        if chosen["test"]:
            raise ConfigError("split.test_folds: must be [] when split.test_subjects names the test subjects")
        subjects = [s for s in subjects if s not in set(held_out)]
        del chosen["test"]
    seen: dict[int, str] = {}
    for name, idx in chosen.items():
        if not idx:
            raise ConfigError(f"split.{name}_folds: must name at least one fold")
        for k in idx:
            if not 0 <= k < n_folds:
                raise ConfigError(f"split.{name}_folds: fold {k} does not exist (n_folds = {n_folds})")
            if k in seen:
                raise ConfigError(f"split.{name}_folds: fold {k} is already used by split.{seen[k]}_folds")
            seen[k] = name
    folds = make_folds(subjects, n_folds, seed)
    out = {name: sorted(s for k in idx for s in folds[k]) for name, idx in chosen.items()}
    if test_subjects is not None:
        out["test"] = held_out
        chosen["test"] = []
    out = {name: out[name] for name in SPLIT_NAMES}
    out.update(
        folds=folds, seed=int(seed), n_folds=int(n_folds), fold_of_split={name: idx for name, idx in chosen.items()}
    )
    return out


def subjects_of_report(report: dict) -> list[str]:
    """Subjects of a validation report: every subject folder found (so that skipping one bad scan
    does not reshuffle the folds), falling back to the subjects of the valid scans."""
    subjects = report.get("subjects") or sorted({s["subject"] for s in report["scans"]})
    return sorted(subjects)


def run_split(report: dict, out_path, split_cfg: dict, held_out_subjects: Sequence[str] | None = None) -> dict:
    """Workflow entry point: split the report's subjects per ``config["split"]``, write JSON.
    ``held_out_subjects``: the simulator's held-out subjects, the test split under
    ``split.test_subjects: held_out`` (the rule reads them from the dataset's sim_params.json)."""
    held_out = split_cfg.get("test_subjects", "folds") == "held_out"
    if held_out and not held_out_subjects:
        raise ConfigError(
            "split.test_subjects: held_out needs the simulator's held-out subjects (simulate.test_subjects > 0)"
        )
    result = split_subjects(
        subjects_of_report(report),
        n_folds=split_cfg.get("n_folds", 5),
        seed=split_cfg.get("seed", 4),
        train_folds=split_cfg.get("train_folds", (0, 1, 2)),
        val_folds=split_cfg.get("val_folds", (3,)),
        test_folds=split_cfg.get("test_folds", (4,)),
        test_subjects=list(held_out_subjects) if held_out else None,
    )
    write_json(out_path, result)
    return result
