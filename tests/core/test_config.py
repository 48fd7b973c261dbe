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
    from ultrasodm.models.variants import variant_spec

    overlays = sorted((REPO / "config" / "ablations").glob("*.yaml"))
    assert overlays
    default = load_config()
    base = set(default["variants"])
    for path in overlays:
        cfg = load_config(path)
        added = set(cfg["variants"]) - base
        # an ablation adds variants, or (a data regime such as hard_synthetic) changes the simulator
        assert added or cfg["simulate"] != default["simulate"], f"{path.name} adds no variant and keeps the data"
        for name in added:
            variant_spec(cfg, name)  # resolves: components and architecture keys are known
    hard = load_config(REPO / "config" / "ablations" / "hard_synthetic.yaml")["simulate"]
    assert hard["tremor_hz"] == [1.0, 4.0] and hard["lean_deg"] == [0.0, 0.0] and not hard["consistent_pennation"]
    td = load_config(REPO / "config" / "ablations" / "token_dropout.yaml")
    assert variant_spec(td, "ultrasodm_td")["architecture"]["token_dropout"] == 0.3
    assert "ultrasodm_td" in hitl_variants(td) and "ultrasodm_td" in streaming_variants(td)
    assert "ultrasodm_td" not in hitl_variants(load_config())
