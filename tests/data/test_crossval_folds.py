"""Cross-validation's fold runs: every fold tests once, the roles keep their sizes, bad layouts stop."""

import pytest

from ultrasodm.core.errors import ConfigError
from ultrasodm.data.crossval import crossval_folds, fold_config, fold_configs, rotate_split
from ultrasodm.data.split import split_subjects

TUSREC_SPLIT = {
    "n_folds": 5,
    "seed": 4,
    "train_folds": [0, 1, 2],
    "val_folds": [3],
    "test_folds": [4],
    "test_subjects": "folds",
    "cross_validate": True,
    "cross_validate_folds": None,
}
SUBJECTS = [f"{i:03d}" for i in range(50)]


def test_each_fold_run_tests_its_fold_and_shifts_every_role_alike():
    run = rotate_split(TUSREC_SPLIT, 0)
    assert (run["train_folds"], run["val_folds"], run["test_folds"]) == ([1, 2, 3], [4], [0])
    assert rotate_split(TUSREC_SPLIT, 4)["train_folds"] == [0, 1, 2]  # the configured run itself
    assert run["cross_validate"] is False  # a fold's run does not cross-validate again


def test_every_subject_is_tested_exactly_once_and_never_trains_where_it_tests():
    tested = []
    for k in crossval_folds(TUSREC_SPLIT):
        run = rotate_split(TUSREC_SPLIT, k)
        out = split_subjects(
            SUBJECTS, **{key: run[key] for key in ("n_folds", "seed", "train_folds", "val_folds", "test_folds")}
        )
        assert not set(out["test"]) & (set(out["train"]) | set(out["val"]))
        assert (len(out["train"]), len(out["val"]), len(out["test"])) == (30, 10, 10)
        tested += out["test"]
    assert sorted(tested) == SUBJECTS


def test_chosen_folds_and_their_errors():
    assert crossval_folds({**TUSREC_SPLIT, "cross_validate_folds": [3, 1]}) == [3, 1]
    for bad in ([5], [1, 1], []):
        with pytest.raises(ConfigError, match="cross_validate_folds"):
            crossval_folds({**TUSREC_SPLIT, "cross_validate_folds": bad})


@pytest.mark.parametrize(
    "override, match",
    [
        ({"test_subjects": "held_out", "test_folds": []}, "test_subjects: folds"),
        ({"train_folds": [0, 1], "test_folds": [3, 4]}, "exactly one test fold"),
    ],
)
def test_a_split_that_cannot_rotate_is_a_config_error(override, match):
    with pytest.raises(ConfigError, match=match):
        crossval_folds({**TUSREC_SPLIT, **override})


def test_fold_configs_change_the_split_and_the_experiment_only():
    config = {"split": TUSREC_SPLIT, "tracking": {"experiment": "x", "uri": "sqlite:///a.db"}, "seeds": [0, 1]}
    runs = fold_configs(config)
    assert list(runs) == [f"fold{k}" for k in range(5)]
    assert runs["fold4"] is None  # the configured test fold: the workflow's own run, not run again
    one = runs["fold2"]
    assert one["split"]["test_folds"] == [2] and one["tracking"] == {
        "experiment": "x-crossval-fold2",
        "uri": "sqlite:///a.db",
    }
    assert one["seeds"] == [0, 1] and config["tracking"]["experiment"] == "x"  # the input is not changed
    assert fold_configs({**config, "split": {**TUSREC_SPLIT, "cross_validate": False}}) == {}
    assert fold_config(config, 0)["split"]["val_folds"] == [4]
