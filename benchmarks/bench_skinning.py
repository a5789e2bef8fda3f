"""Cost of forward skinning's correspondence search, relative to one occupancy query.

    python benchmarks/bench_skinning.py [--points N] [--repeats R] [--threads T]

Measured in one run (CPU seconds, best of R, one torch thread by default), on
N posed points of an out-of-distribution pose (half uniform in the posed box,
half within 1 cm of the surface), nine starts each:

- the search with SNARF's weight MLP, with the voxel-baked body weights, and
  with the voxel-baked blend sum_k w_k B_k (Fast-SNARF), each divided by the
  time of one canonical occupancy query on the same N points (the lecture's
  4 x 128 network, and an 8 x 256 SNARF-size network for SNARF's "about 10x");
- Broyden steps to converge (median, 99th percentile of the valid starts) and
  the fraction of starts that converge, with at most 50 steps (SNARF) and
  with 10 (Fast-SNARF's fixed budget).

Target of the issue: 3x or less with the voxel-baked weights.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

import torch  # noqa: E402

from vatutor.experiments.lecture05 import search_cost  # noqa: E402

FIELDS = (("mlp_weights", "SNARF weight MLP (4 x 128)"), ("voxel_weights", "voxel-baked weights (24 ch)"),
          ("voxel_transforms", "voxel-baked sum_k w_k B_k (12 ch)"))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--points", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    for steps in (50, 10):
        r = search_cost(args.points, repeats=args.repeats, max_steps=steps)
        print(f"\ncorrespondence search, {args.points} points x 9 starts, at most {steps} Broyden steps")
        print(f"  one occupancy query: {r['occupancy_s'] * 1e3:.1f} ms (4 x 128 + PE), "
              f"{r['snarf_occupancy_s'] * 1e3:.1f} ms (8 x 256, SNARF size)")
        print(f"  {'weights field':36s} {'search ms':>10s} {'/ occupancy':>12s} {'/ SNARF-size':>13s}")
        for key, label in FIELDS:
            print(f"  {label:36s} {r[key + '_s'] * 1e3:10.1f} {r[key + '_ratio']:11.1f}x "
                  f"{r[key + '_ratio_snarf_net']:12.1f}x")
        print(f"  Broyden steps (valid starts): median {r['steps_median']:.0f}, p99 {r['steps_p99']:.0f}; "
              f"converged starts {r['converged']:.1%}, points with a root {r['point_has_root']:.1%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
