"""What local features cost (lecture 02): the global-latent model next to the IF-Net.

    python benchmarks/bench_lecture02.py [--points N] [--repeats K] [--threads T]

Measures in one run, on the same observation (a 32^3 sparse-point grid of a
posed body): parameters, the per-shape encoding (one z vs all feature
grids), the decoder input per query, one encoding's wall time and the wall
time of N occupancy queries (best of K). Untrained weights: costs do not
depend on training. Prints the table and the IF-Net / global ratios.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

import torch  # noqa: E402

from vatutor import ifnet  # noqa: E402
from vatutor.experiments import lecture02 as E2  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    data = ifnet.make_shapes("test_in", 1, n_queries=100, progress=False)
    grid = data.inputs["sparse"][:1]
    models = {"global": ifnet.GlobalOccupancyNet(), "ifnet": ifnet.IFNet()}
    costs = {name: E2.model_costs(m, grid, n_points=args.points, repeats=args.repeats)
             for name, m in models.items()}
    print(f"lecture 02 costs ({args.threads} torch thread(s), best of {args.repeats})")
    print(E2.costs_table(costs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
