"""Rule embed_frames: the encoder's embedding of every frame of one split."""

import sys

from ultrasodm.core.rulekit import rule_job

with rule_job(snakemake) as smk:
    from ultrasodm.priors.contrastive import embed_cache

    summary = embed_cache(
        smk.input.encoder,
        smk.input.cache,
        smk.output.embeddings,
        smk.threads,
        device=smk.params.device,
    )
    print(f"embed_frames: {summary}", file=sys.stderr)
