"""The ablation's buildup chain (ultrasodm.models.variants.check_ablation_chain): every row with a
parent differs from it in exactly the factors it declares, in the default config and as the
paper's order has it; a row that changes more, or less, than it declares stops the workflow."""

import copy

import pytest

from testkit.config import load_config
from ultrasodm.core.errors import ConfigError
from ultrasodm.models.variants import check_ablation_chain, spec_differences, variant_seeds


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def test_every_row_differs_from_its_parent_in_exactly_its_declared_factors(cfg):
    parents = check_ablation_chain(cfg)
    for name, parent in parents.items():
        declared = cfg["variants"][name]["changes"]
        differing = spec_differences(cfg, name, parent)
        assert differing, name
        # every differing key is covered by a declared factor, and every factor by a differing key
        assert all(any(k == d or k.startswith(d + ".") for d in declared) for k in differing), (name, differing)
        assert all(any(k == d or k.startswith(d + ".") for k in differing) for d in declared), (name, declared)
        assert set(variant_seeds(cfg, name)) <= set(variant_seeds(cfg, parent))


def test_the_paper_chain_one_factor_a_row(cfg):
    """Baseline -> + optical flow -> + Inner Mamba -> + Dual Mamba (patch tokens and both streams,
    which need them) -> + contrastive priors (UltrasODM) -> + uncertainty weighting (+HITL)."""
    parents = check_ablation_chain(cfg)
    chain, row = [], "ultrasodm_uw"
    while row in parents:
        chain.append((row, cfg["variants"][row]["changes"]))
        row = parents[row]
    assert row == "baseline"
    assert chain[::-1] == [
        ("flow", ["components.flow"]),
        ("flow_mamba", ["components.temporal"]),
        ("dual_stream", ["components.tokens", "components.streams"]),
        ("ultrasodm", ["components.priors"]),
        ("ultrasodm_uw", ["uncertainty_weighting"]),
    ]
    # the long-context row is the Inner-Mamba row with its state over the whole scan, nothing else
    assert parents["flow_mamba_long"] == "flow_mamba"
    assert spec_differences(cfg, "flow_mamba_long", "flow_mamba") == [
        "architecture.time_positions",
        "training.batch_size",
        "training.curriculum.end",
        "training.curriculum.start",
        "training.predict.window",
    ]
    assert len(variant_seeds(cfg, "flow")) >= 5  # the buildup rows' seeds for the intervals


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda v: v["flow_mamba"]["components"].update(tokens="patch"), "undeclared: \\['components.tokens'\\]"),
        (lambda v: v["flow"].update(changes=["components.flow", "components.priors"]), "declared, unchanged"),
        (lambda v: v["flow"].update(changes=[]), "must declare the factor"),
        (lambda v: v["flow"].update(parent="flow"), "its own parent"),
        (lambda v: v["baseline"].update(seeds=[0, 1]), "not seeds of its parent"),
    ],
)
def test_a_row_that_changes_other_than_it_declares_is_refused(cfg, edit, match):
    broken = copy.deepcopy(cfg)
    edit(broken["variants"])
    with pytest.raises(ConfigError, match=match):
        check_ablation_chain(broken)


def test_seeds_of_the_hitl_layer_and_of_each_row(cfg):
    from ultrasodm.models.variants import all_seeds, hitl_seeds, variant_runs

    assert (
        hitl_seeds(cfg) == [0, 1, 2]
        and variant_seeds(cfg, "cnn_of") == [0]
        and variant_seeds(cfg, "ultrasodm_fps_only") == [0, 1, 2]
    )
    assert all_seeds(cfg) == [0, 1, 2, 3, 4]
    runs = variant_runs(cfg)
    assert ("ultrasodm", 4) in runs and ("cnn_of", 1) not in runs and len(runs) == len(set(runs))
    broken = copy.deepcopy(cfg)
    broken["uncertainty"]["seeds"] = [0, 7]  # seed 7 trains no uncertainty variant
    with pytest.raises(ConfigError, match="uncertainty.seeds"):
        hitl_seeds(broken)
