"""Subject-level split: the baselines' folds, disjointness, configuration errors."""

import json

import pytest

from ultrasodm.core.errors import ConfigError
from ultrasodm.data.split import make_folds, run_split, split_subjects

TUSREC_SUBJECTS = [f"{i:03d}" for i in range(50)]


def test_reproduces_the_tusrec_baseline_test_fold():
    folds = make_folds(TUSREC_SUBJECTS, n_folds=5, seed=4)
    assert [int(s) for s in folds[4]] == [1, 4, 5, 6, 9, 15, 19, 25, 30, 46]
    assert [len(f) for f in folds] == [10] * 5


def test_splits_are_disjoint_and_cover_every_subject():
    out = split_subjects(TUSREC_SUBJECTS)
    train, val, test = set(out["train"]), set(out["val"]), set(out["test"])
    assert not (train & val or train & test or val & test)
    assert train | val | test == set(TUSREC_SUBJECTS)
    assert (len(train), len(val), len(test)) == (30, 10, 10)
    assert out["test"] == out["folds"][4] and out["val"] == out["folds"][3]
    assert sorted(s for f in out["folds"] for s in f) == TUSREC_SUBJECTS


def test_seeded_and_configurable():
    assert make_folds(TUSREC_SUBJECTS, 5, 4) == make_folds(list(reversed(TUSREC_SUBJECTS)), 5, 4)  # order-free input
    assert make_folds(TUSREC_SUBJECTS, 5, 5) != make_folds(TUSREC_SUBJECTS, 5, 4)
    subjects = [f"{i:03d}" for i in range(12)]
    assert [len(f) for f in make_folds(subjects, 5, 4)] == [3, 3, 2, 2, 2]
    out = split_subjects(subjects, n_folds=4, train_folds=[0, 1], val_folds=[2], test_folds=[3])
    assert len(out["train"]) == 6 and len(out["test"]) == 3


@pytest.mark.parametrize(
    "kwargs, key",
    [
        (dict(train_folds=[0, 1, 3]), "split.val_folds"),
        (dict(test_folds=[5]), "split.test_folds"),
        (dict(val_folds=[]), "split.val_folds"),
        (dict(n_folds=60), "split.n_folds"),
    ],
)
def test_bad_split_config_names_the_key(kwargs, key):
    with pytest.raises(ConfigError, match=key):
        split_subjects(TUSREC_SUBJECTS, **kwargs)


def test_run_split_uses_every_subject_of_the_report(tmp_path):
    # subject 002 has only skipped scans: it still counts, so the folds do not reshuffle
    report = {
        "subjects": ["000", "001", "002", "003", "004"],
        "scans": [{"subject": s} for s in ["000", "001", "003", "004"]],
    }
    out = run_split(report, tmp_path / "split.json", {"n_folds": 5, "seed": 4})
    assert json.loads((tmp_path / "split.json").read_text()) == out
    assert sorted(out["train"] + out["val"] + out["test"]) == report["subjects"]


def test_held_out_subjects_are_exactly_the_test_split_and_the_folds_never_see_them():
    subjects = [f"{i:03d}" for i in range(22)]
    held_out = subjects[14:]
    out = split_subjects(
        subjects, n_folds=7, train_folds=range(6), val_folds=[6], test_folds=[], test_subjects=held_out
    )
    assert out["test"] == held_out and (len(out["train"]), len(out["val"])) == (12, 2)
    assert not set(held_out) & {s for f in out["folds"] for s in f}
    # the folds are those of the other subjects alone: adding held-out subjects never reshuffles them
    assert out["folds"] == make_folds(subjects[:14], 7, 4)
    with pytest.raises(ConfigError, match="split.test_folds"):
        split_subjects(subjects, n_folds=7, train_folds=range(6), val_folds=[6], test_folds=[0], test_subjects=held_out)
    with pytest.raises(ConfigError, match="split.test_subjects"):
        split_subjects(
            subjects[:14], n_folds=7, train_folds=range(6), val_folds=[6], test_folds=[], test_subjects=held_out
        )


def test_run_split_reads_the_held_out_subjects_only_when_asked(tmp_path):
    report = {"subjects": [f"{i:03d}" for i in range(6)], "scans": []}
    cfg = {"n_folds": 4, "train_folds": [0, 1, 2], "val_folds": [3], "test_folds": [], "test_subjects": "held_out"}
    out = run_split(report, tmp_path / "split.json", cfg, held_out_subjects=["004", "005"])
    assert out["test"] == ["004", "005"]
    with pytest.raises(ConfigError, match="simulate.test_subjects"):
        run_split(report, tmp_path / "split.json", cfg, held_out_subjects=[])
