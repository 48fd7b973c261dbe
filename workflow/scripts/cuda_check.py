"""Short check of a GPU node: a few training steps of the full model with mixed precision and
gradient checkpointing, and one streaming benchmark; writes JSON (see ultrasodm.bench.cuda_check).

    python workflow/scripts/cuda_check.py --device cuda --out cuda_check.json
    python workflow/scripts/cuda_check.py --device cpu --configfile config/config.yaml --steps 2 --stream-frames 12 --out /tmp/c.json
"""

import sys

from ultrasodm.bench.cuda_check import main

sys.exit(main())
