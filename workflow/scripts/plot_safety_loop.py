"""Rule plot_safety_loop: sigma^2, gate, saliency, heatmap and prompt along one test scan."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.core.utils import set_threads
from ultrasodm.reporting.jobs import plot_safety_loop
from ultrasodm.training.data import SplitFiles

inp, p = snakemake.input, snakemake.params
set_threads(snakemake.threads)
files = SplitFiles(inp.test_cache, inp.get("test_flow"), inp.get("test_embedding"), inp.get("test_group"))
try:
    shown = plot_safety_loop(
        inp.model,
        files,
        inp.frames,
        inp.thresholds,
        [snakemake.output.png, snakemake.output.pdf],
        window=p.window,
        ig_steps=p.ig_steps,
        k=p.k,
        seed=p.mc_seed,
        scan=p.scan,
        n_examples=p.n_examples,
    )
    print(f"plot_safety_loop: scan {shown['scan']}, frames {shown['frames']}", file=sys.stderr)
except (DataError, ConfigError) as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
