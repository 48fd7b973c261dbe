"""Rule embed_frames: the encoder's embedding of every frame of one split."""

import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.priors.contrastive import embed_cache

try:
    summary = embed_cache(
        snakemake.input.encoder,
        snakemake.input.cache,
        snakemake.output.embeddings,
        snakemake.threads,
        device=snakemake.config["device"],
    )
    print(f"embed_frames: {summary}", file=sys.stderr)
except (DataError, ConfigError) as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
