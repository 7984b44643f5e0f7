"""Time per sample of two line / plane checkpoints side by side on the same spec test samples (issue 20's 2x bound).

Usage: python scripts/compare_subspace_time.py OLD.json NEW.json [--samples N]
Each sample: build the network input (neighbour features included) and run Predictor.predict, old and new
interleaved so that a loaded machine slows both alike; prints the median of each and their ratio.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from hdcore.checkpoints import load_checkpoint
from hdcore.data.subspace import TEST_SEED, generate_sample
from hdcore.pipelines.subspace import subspace_input


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("old")
    parser.add_argument("new")
    parser.add_argument("--samples", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    models = [load_checkpoint(args.old), load_checkpoint(args.new)]
    task, dimension = models[0].meta["task"], int(models[0].meta["dimension"])
    times: list[list[float]] = [[], []]
    for i in range(args.samples + 1):  # sample 0 warms up
        sample = generate_sample(task, dimension, np.random.default_rng([TEST_SEED, i]))
        for j, model in enumerate(models):
            p = model.predictor
            start = time.perf_counter()
            p.predict([subspace_input(sample.points, p.in_channels, features=p.input_features)])
            if i:
                times[j].append(time.perf_counter() - start)
    old, new = (float(np.median(t)) * 1e3 for t in times)
    print(f"{task} {dimension}D, {args.samples} samples, 1 thread: old {old:.0f} ms, new {new:.0f} ms, "
          f"new / old = {new / old:.2f}")


if __name__ == "__main__":
    main()
