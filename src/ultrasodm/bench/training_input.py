"""How fast the trainer's input reads a lazily opened split (``training.in_memory: false``), with
the windows read in its own process or in DataLoader worker processes (``training.num_workers``).

At paper scale a training step's 16 windows of 7 frames and 6 flows at 240 x 320 come from the
HDF5 files, and their reading must stay below the GPU's step time (docs/cluster.md). This times
the trainer's DataLoader (``training.data.window_loader`` over a ``WindowDataset`` passing frames
and flow as stored, in ``epoch_order``) for each worker count, reading the same windows in each,
and writes windows/s and s/step to JSON; ``--converted`` times windows converted to float32 in the
loader instead (what the trainer passed before the conversion moved to the device). It is run
by hand on a run's cache and flow, for example the TUS-REC-size smoke run's::

    python -m ultrasodm.bench.training_input --cache results/cache/train.h5 \\
        --flow results/flow/train.h5 --workers 0 2 --out benchmarks/performance/training_input.json

The first pass over the windows warms the page cache, so each worker count reads warm data.
"""

from __future__ import annotations

import argparse
import time
from typing import Sequence

from ultrasodm.core.utils import write_json
from ultrasodm.training.data import SplitFiles, WindowDataset, epoch_order, load_split, window_loader


def window_read_rate(
    files: SplitFiles,
    workers: Sequence[int],
    window: int = 7,
    batch: int = 16,
    steps: int = 20,
    seed: int = 0,
    converted: bool = False,
) -> dict:
    """Seconds per step and windows per second of reading ``steps`` batches of ``batch`` windows,
    for each DataLoader worker count in ``workers`` (the same windows each time)."""
    data = load_split(files, in_memory=False)
    dataset = WindowDataset(data, window, convert=converted)  # the trainer's windows are not converted
    order = epoch_order(len(dataset), steps * batch, seed, 0)

    def read_all(num_workers: int) -> float:
        start = time.perf_counter()
        for _ in window_loader(dataset, batch, order, num_workers):
            pass
        return time.perf_counter() - start

    read_all(0)  # warm the page cache: every worker count then reads the same warm windows
    rows = []
    for n in workers:
        seconds = read_all(int(n))
        rows.append(
            {
                "num_workers": int(n),
                "seconds": seconds,
                "s_per_step": seconds / steps,
                "windows_per_s": steps * batch / seconds,
            }
        )
    return {
        "cache": str(files.cache),
        "flow": files.flow,
        "window": window,
        "batch_windows": batch,
        "steps": steps,
        "converted_in_loader": converted,
        "image_size": list(data.attrs["image_size"]),
        "runs": rows,
    }


def main(argv: Sequence[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", required=True)
    parser.add_argument("--flow", default=None)
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    parser.add_argument("--window", type=int, default=7)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--converted", action="store_true", help="convert to float32 in the loader")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    files = SplitFiles(args.cache, args.flow)
    result = window_read_rate(files, args.workers, args.window, args.batch, args.steps, converted=args.converted)
    write_json(args.out, result)
    for row in result["runs"]:
        print(
            f"num_workers {row['num_workers']}: {row['s_per_step']:.3f} s a step, {row['windows_per_s']:.1f} windows/s"
        )
    return result


if __name__ == "__main__":
    main()
