"""CPU seconds and peak memory of lecture 07's parts, at one torch thread.

    python benchmarks/bench_lecture07.py

The lecture's budget is 120 CPU seconds in all (aim: 96); this shows where they go:
the gDNA data, its two trainings and evaluations, the detail GAN, and SMPLicit.
"""
from __future__ import annotations

import resource
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from vatutor.experiments import lecture07 as L  # noqa: E402


def cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main() -> None:
    torch.set_num_threads(1)
    rows, t = [], cpu()
    setup = L.gdna_setup(seed=0)
    rows.append(("gDNA data (12 subjects x 3 poses)", cpu() - t))
    t = cpu()
    exp = L.gdna_experiment(seed=0, setup=setup, progress=False)
    rows.append(("gDNA: 2 trainings + claims 1-3", cpu() - t))
    t = cpu()
    L.detail_experiment(seed=0, field=exp["fields"]["warp"], progress=False)
    rows.append(("detail: L1 and GAN (claim 4)", cpu() - t))
    t = cpu()
    L.smplicit_experiment(seed=0, progress=False)
    rows.append(("SMPLicit: 5 trainings + claims", cpu() - t))
    total = sum(s for _, s in rows)
    for name, s in rows + [("total (experiments only)", total)]:
        print(f"{name:36s} {s:7.1f} s CPU")
    print(f"peak memory {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
