# Opt-in ablation: the project's flow prior, a branch off the paper's chain. `flow_history` is the
# "+ optical flow" row whose pairs' flow also carries the causal mean flow of the last 31 pairs
# (1.5 s, the time a Per sweep's direction needs on the built-in data; docs/simulator.md,
# docs/experiments.md). Its one factor against its parent `flow` is architecture.flow_context; the
# effects table and the drift curves then show it beside the whole-scan Mamba row, the other way of
# giving the network motion history.
#
#   snakemake --cores 2 --configfile config/ablations/flow_history.yaml
#
# Cost: 5 more trainings (~1 min each on the 2-core machine) and their evaluation, which is why it
# is not in the default run (which already runs past its 30-minute budget: README, Results).
variants:
  flow_history:                    # the project's flow prior, not the paper's: a branch off the chain
    description: "+ flow context: each pair's flow also carries the causal mean flow of the last 31 pairs (1.5 s)"
    label: + Flow context
    role: ablation
    colour: "#aec7e8"
    components: {encoder: efficientnet, flow: blend, tokens: pool}
    architecture: {flow_context: 31}
    parent: flow
    changes: [architecture.flow_context]
ablation:
  drift_variants: [flow_mamba, flow_mamba_long, flow_history]
