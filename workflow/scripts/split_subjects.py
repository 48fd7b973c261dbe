"""Rule split_subjects: subject-level folds (TUS-REC baseline shuffle) -> split.json."""

import json
import sys

sys.stderr = open(snakemake.log[0], "w")

from ultrasodm.core.errors import ConfigError
from ultrasodm.data.split import run_split

try:
    with open(snakemake.input.report) as f:
        run_split(json.load(f), snakemake.output.split, snakemake.params.split)
except ConfigError as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
