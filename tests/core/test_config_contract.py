"""The config a job reads: slices of the config and the record of the reads (the tiny workflow test
applies them to every rule)."""

from __future__ import annotations

import copy
import json

import pytest

from ultrasodm.core.config_contract import (
    TrackedConfig,
    config_slice,
    declare,
    declarer,
    reads_key,
    uncovered_reads,
    untracked,
)

CFG = {
    "training": {"lr": 0.1, "predict": {"window": 7, "stride": 2}, "curriculum": {"end": 7}},
    "variants": {"flow": {"label": "+ flow", "model": "network"}, "baseline": {"model": "network"}},
    "device": "cpu",
}


def tracked(cfg):
    reads: set[str] = set()
    return TrackedConfig(cfg, reads.add), reads


def test_a_leaf_taken_a_key_missed_and_a_section_iterated_are_reads_indexing_is_not():
    cfg, reads = tracked(CFG)
    assert cfg["training"]["predict"]["stride"] == 2
    assert cfg["training"].get("missing", 3) == 3
    assert "flow" in cfg["variants"]
    assert reads == {"training.predict.stride", "training.missing", "variants.flow"}
    reads.clear()
    assert sorted(cfg["variants"]) == ["baseline", "flow"]
    json.dumps(cfg["training"]["curriculum"])
    assert copy.deepcopy(cfg["training"]["predict"]) == {"window": 7, "stride": 2}
    assert {"variants", "training.curriculum", "training.predict"} <= reads


def test_the_root_s_keys_and_untracked_copies_read_nothing():
    cfg, reads = tracked(CFG)
    assert set(cfg.keys()) == set(CFG)
    plain = untracked(cfg)
    assert plain == CFG and type(plain["training"]) is dict
    assert bool(cfg["variants"]) and reads == set()


def test_declare_slices_exactly_the_declared_paths():
    contract = declare(CFG, ["training", "-training.predict", "training.predict.window", "variants.flow", "no.such"])
    assert contract["values"] == {
        "training": {"lr": 0.1, "predict": {"window": 7}, "curriculum": {"end": 7}},
        "variants": {"flow": {"label": "+ flow", "model": "network"}},
    }
    assert config_slice(CFG, ["variants.baseline.model"]) == {"variants": {"baseline": {"model": "network"}}}
    with pytest.raises(KeyError, match="device"):
        config_slice(CFG, ["device.x"])


def test_uncovered_reads_flag_what_the_declaration_hides_or_leaves_out():
    paths = ["training", "-training.predict", "training.predict.window", "variants.flow"]
    ok = ["training", "training.lr", "training.predict", "training.predict.window", "variants.flow.label"]
    assert uncovered_reads(ok, paths) == []
    # the stride is excluded, other variants are not declared, and neither is all of `variants`
    assert uncovered_reads(["training.predict.stride", "variants.baseline", "variants", "device"], paths) == [
        "device",
        "training.predict.stride",
        "variants",
        "variants.baseline",
    ]
    assert reads_key(["training.predict"], paths, "training.predict.window")
    assert not reads_key(["training"], paths, "training.predict.stride")  # excluded: not seen
    assert not reads_key(["training.lr"], ["training"], "training.predict.stride")


def test_the_rule_files_declare_fills_a_job_s_wildcards():
    class Wildcards(dict):  # what a params function receives: .items() of the job's wildcards
        pass

    declare_paths = declarer(CFG)
    assert declare_paths("device") == {"paths": ["device"], "values": {"device": "cpu"}}
    per_job = declare_paths("variants.{variant}.model")
    assert per_job(Wildcards(variant="baseline")) == {
        "paths": ["variants.baseline.model"],
        "values": {"variants": {"baseline": {"model": "network"}}},
    }
