"""ultrasodm.core.config: the config outside Snakemake is the one the workflow validates."""

import pytest

from ultrasodm.core.config import REPO, load_config, read_yaml_mapping
from ultrasodm.core.errors import ConfigError


def test_defaults_are_filled_and_overlays_merge_recursively():
    cfg = load_config()
    assert cfg["training"]["in_memory"] is True  # a schema default, not in config.yaml
    assert (
        cfg["training"]["steps_per_epoch"]
        == read_yaml_mapping(REPO / "config/config.yaml")["training"]["steps_per_epoch"]
    )
    paper = load_config(REPO / "config" / "tusrec2024.yaml", {"training": {"epochs": 2}})
    assert paper["training"]["epochs"] == 2 and paper["training"]["batch_frames"] == 112
    assert paper["device"] == "auto" and "linear" in paper["variants"]  # variants: {} merges into the base's
    # the paper's three runs for every network row, Table 1's comparison methods included
    from ultrasodm.models.variants import variant_runs

    seeds = {}
    for variant, seed in variant_runs(paper):
        seeds.setdefault(variant, []).append(seed)
    assert all(s == [0, 1, 2] for v, s in seeds.items() if v != "linear"), seeds


def test_an_overlay_drops_a_row_with_null_and_config_files_merge_in_order(tmp_path):
    cfg = load_config(overrides={"variants": {"cnn_of": None, "dc2net": None}})
    assert "cnn_of" not in cfg["variants"] and "dc2net" not in cfg["variants"] and "ultrasom" in cfg["variants"]
    first, second = tmp_path / "a.yaml", tmp_path / "b.yaml"
    first.write_text("training: {epochs: 2, steps_per_epoch: 3}\n")
    second.write_text("training: {epochs: 4}\n")
    merged = load_config([first, second])
    assert merged["training"]["epochs"] == 4 and merged["training"]["steps_per_epoch"] == 3


def test_tusrec_scale_smoke_runs_the_paper_settings_on_a_few_full_size_scans():
    from ultrasodm.models.variants import check_ablation_chain, variant_runs

    cfg = load_config([REPO / "config" / "tusrec2024.yaml", REPO / "config" / "ablations" / "tusrec_scale_smoke.yaml"])
    assert list(cfg["variants"]) == ["linear", "baseline", "flow", "ultrasodm"]
    assert variant_runs(cfg) == [(v, 0) for v in cfg["variants"]]
    sim = cfg["simulate"]
    assert sim["image_size"] == [480, 640] and sim["n_frames"] == 500 and sim["n_subjects"] == 3
    assert cfg["data"]["source"] == "synthetic" and cfg["preprocess"]["image_size"] == [240, 320]
    assert cfg["training"]["in_memory"] is False and cfg["training"]["architecture"]["dim"] == 256
    assert check_ablation_chain(cfg) == {"flow": "baseline"}  # UltrasODM's parent is not in this run


def test_tusrec_crossval_tests_every_one_of_the_five_folds_once():
    from ultrasodm.data.crossval import fold_configs

    cfg = load_config([REPO / "config" / "tusrec2024.yaml", REPO / "config" / "tusrec2024_crossval.yaml"])
    runs = fold_configs(cfg)
    assert list(runs) == [f"fold{k}" for k in range(5)] and runs["fold4"] is None  # fold 4: the run itself
    assert [run["split"]["test_folds"] for run in list(runs.values())[:4]] == [[0], [1], [2], [3]]
    assert all(
        len(run["split"]["train_folds"]) == 3 and run["variants"] == cfg["variants"] for run in list(runs.values())[:4]
    )
    assert fold_configs(load_config(REPO / "config" / "tusrec2024.yaml")) == {}  # off unless asked for


def test_bad_configs_say_file_key_and_problem(tmp_path):
    with pytest.raises(ConfigError, match=r"config\.yaml: invalid config: training\.epochs: 0 is less than"):
        load_config(overrides={"training": {"epochs": 0}})
    with pytest.raises(ConfigError, match=r"'epochz' was unexpected"):
        load_config(overrides={"training": {"epochz": 3}})
    listed = tmp_path / "list.yaml"
    listed.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match=r"list\.yaml: a config must be a mapping, got list"):
        load_config(listed)
    broken = tmp_path / "broken.yaml"
    broken.write_text("training: [1,\n")
    with pytest.raises(ConfigError, match=r"broken\.yaml: cannot read config"):
        read_yaml_mapping(broken)


def test_every_opt_in_ablation_is_a_valid_overlay_that_adds_its_variants():
    from ultrasodm.bench.plan import streaming_variants
    from ultrasodm.hitl.plan import hitl_variants
    from ultrasodm.models.variants import check_ablation_chain, variant_spec

    overlays = sorted((REPO / "config" / "ablations").glob("*.yaml"))
    assert overlays
    default = load_config()
    base = set(default["variants"])
    for path in overlays:
        cfg = load_config(path)
        added = set(cfg["variants"]) - base
        # an ablation adds variants, or (a data regime such as hard_synthetic) changes the simulator, or
        # (a regime of every variant) the shared training settings, or (comparison_seeds) the seeds of rows
        changes = cfg["simulate"] != default["simulate"] or cfg["training"] != default["training"]
        kept = base & set(cfg["variants"])
        reseeded = any(cfg["variants"][v].get("seeds") != default["variants"][v].get("seeds") for v in kept)
        assert added or changes or reseeded, f"{path.name} adds no variant and keeps the data, training and seeds"
        for name in added:
            variant_spec(cfg, name)  # resolves: components and architecture keys are known
        check_ablation_chain(cfg)  # an added row with a parent differs from it in what it declares
    hard_cfg = load_config(REPO / "config" / "ablations" / "hard_synthetic.yaml")
    hard = hard_cfg["simulate"]
    assert hard["tremor_hz"] == [1.0, 4.0] and hard["lean_deg"] == [0.0, 0.0] and not hard["consistent_pennation"]
    # the earlier regime keeps its 10 subjects in 5 folds (a fold the test split), while the default
    # trains on 12 of 18 (6 validate) and tests on 32 held-out subjects of their own seed
    assert hard["n_subjects"] == 10 and hard["test_subjects"] == 0 and hard_cfg["split"]["test_folds"] == [4]
    assert hard_cfg["split"]["test_subjects"] == "folds"
    assert default["simulate"]["n_subjects"] == 18 and len(default["split"]["train_folds"]) == 6
    assert len(default["split"]["val_folds"]) == 3
    assert default["simulate"]["test_subjects"] >= 8 and default["split"]["test_subjects"] == "held_out"
    # the paper's per-pair flow everywhere but the flow_context row, its own factor
    assert variant_spec(default, "ultrasodm")["architecture"]["flow_context"] == 0
    # Table 1's comparison methods: one seed by default, the paper's three in their overlay
    seeds = load_config(REPO / "config" / "ablations" / "comparison_seeds.yaml")["variants"]
    for name in ("cnn_of", "dc2net", "ultrasom"):
        assert default["variants"][name]["seeds"] == [0] and seeds[name]["seeds"] == [0, 1, 2]
    history = load_config(REPO / "config" / "ablations" / "flow_history.yaml")
    assert variant_spec(history, "flow_history")["architecture"]["flow_context"] == 31
    assert "flow_history" not in default["variants"] and "flow_history" in history["ablation"]["drift_variants"]
    td = load_config(REPO / "config" / "ablations" / "token_dropout.yaml")
    assert variant_spec(td, "ultrasodm_td")["architecture"]["token_dropout"] == 0.3
    assert "ultrasodm_td" in hitl_variants(td) and "ultrasodm_td" in streaming_variants(td)
    assert "ultrasodm_td" not in hitl_variants(load_config())
    het = load_config(REPO / "config" / "ablations" / "heteroscedastic.yaml")
    assert variant_spec(het, "ultrasodm_het")["heteroscedastic"] and "ultrasodm_het" in hitl_variants(het)
    # the default run has no heteroscedastic head: its HITL variants give MC dropout and the ensemble only
    assert not any(variant_spec(default, v).get("heteroscedastic") for v in hitl_variants(default))


def test_default_config_names_only_variants_it_defines():
    cfg = load_config()
    defined = set(cfg["variants"])
    assert set(cfg["report"]["trajectory"]["variants"]) <= defined
    for path in [REPO / "config" / "tusrec2024.yaml", *sorted((REPO / "config" / "ablations").glob("*.yaml"))]:
        overlay = load_config(path)
        assert set(overlay["report"]["trajectory"]["variants"]) <= set(overlay["variants"]), path.name
    # the lists that named variants outside their entries are gone: an old overlay fails loudly
    with pytest.raises(ConfigError, match="variants"):
        load_config(overrides={"uncertainty": {"variants": ["ultrasodm"]}})


def test_display_keys_and_stages_live_in_the_variant_entry():
    from ultrasodm.bench.plan import streaming_variants
    from ultrasodm.hitl.plan import hitl_variants
    from ultrasodm.models.variants import DISPLAY_KEYS, full_variant, training_entry, variant_display, variant_spec

    cfg = load_config()
    entries = cfg["variants"]
    display = variant_display(cfg)
    assert list(display) == list(entries)  # no `order` in the default config: config order
    for name, entry in entries.items():
        assert display[name]["label"] == (entry["label"] or name)
        assert display[name]["role"] == entry["role"]
        assert not set(DISPLAY_KEYS) & set(training_entry(cfg, name))
    assert [n for n in entries if entries[n]["role"] == "full"][:1] == [full_variant(cfg)]
    assert hitl_variants(cfg) == [n for n in entries if "uncertainty" in entries[n]["stages"]]
    assert streaming_variants(cfg) == [n for n in entries if "streaming" in entries[n]["stages"]]
    # relabelling, recolouring or moving a variant changes neither its model spec nor its training params
    name = full_variant(cfg)
    moved = load_config(overrides={"variants": {name: {"label": "X", "colour": "#000000", "order": -1, "stages": []}}})
    assert variant_spec(moved, name) == variant_spec(cfg, name)
    assert training_entry(moved, name) == training_entry(cfg, name)
    assert list(variant_display(moved))[0] == name and name not in hitl_variants(moved)
    assert hitl_variants(moved) == [n for n in hitl_variants(cfg) if n != name]  # the others keep theirs
    with pytest.raises(ConfigError, match="colour"):
        load_config(overrides={"variants": {name: {"colour": "red"}}})


def test_no_variant_name_is_hard_coded_in_code_or_rules():
    """Variant names live in the config only. Three names are also other words of the project and
    are skipped where they mean those: `flow` (the config section, the HDF5 dataset, an input's
    key), `ultrasodm` (the package's own command name) and `linear` in the learnability stage (its
    constant-motion ceiling, computed there, not the trained variant)."""
    import re

    names = set(load_config()["variants"])
    for path in sorted((REPO / "config" / "ablations").glob("*.yaml")):
        names |= set(load_config(path)["variants"])
    names.discard("flow")
    files = [*(REPO / "src").rglob("*.py"), *(REPO / "rules").glob("*.smk"), REPO / "Snakefile"]
    files += [*(REPO / "workflow" / "scripts").glob("*.py")]
    found = []
    for path in files:
        for number, line in enumerate(path.read_text().splitlines(), 1):
            for name in names:
                other_word = f'prog="{name}"' in line or (name == "linear" and "learnability" in path.parts)
                if re.search(rf"""["']{re.escape(name)}["']""", line) and not other_word:
                    found.append(f"{path.relative_to(REPO)}:{number}: {line.strip()}")
    assert not found, "variant names in code:\n" + "\n".join(found)
