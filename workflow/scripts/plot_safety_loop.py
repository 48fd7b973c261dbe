"""Rule plot_safety_loop: sigma^2, gate, saliency, heatmap and prompt along one test scan."""

import sys

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.reporting.jobs import plot_safety_loop
    from ultrasodm.training.data import SplitFiles

    inp, p = smk.input, smk.params
    files = SplitFiles.from_inputs(inp, "test")
    shown = plot_safety_loop(
        inp.model,
        files,
        inp.frames,
        inp.thresholds,
        [smk.output.png, smk.output.pdf],
        window=p.window,
        ig_steps=p.ig_steps,
        k=p.k,
        seed=p.mc_seed,
        scan=p.scan,
        n_examples=p.n_examples,
    )
    print(f"plot_safety_loop: scan {shown['scan']}, frames {shown['frames']}", file=sys.stderr)
