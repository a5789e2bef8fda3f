"""What meta-learned avatars cost (lecture 09): IGR steps, Reptile iterations, the hypernetwork.

    python benchmarks/bench_lecture09.py [--steps S] [--points N] [--hidden H] [--threads T]

Measured in one run (CPU seconds of this process, one torch thread by default):

- one Adam step on the IGR loss of a SIREN (N surface + N free points; the eikonal and normal terms
  need grad f with create_graph, so every step is a double backward), for SIRENs of 3 x H and
  MetaAvatar's 5 x 256;
- one Reptile iteration (``meta.reptile_step``: 2 subjects x 5 inner steps);
- one step of the pose hypernetwork (3 frames, per-frame weights) against one static step;
- the surface extraction of ``experiments.lecture09.surface_of`` (marching cubes at 48^3 and projection).

Prints the numbers; timings depend on the machine and are never asserted.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

import torch  # noqa: E402

from vatutor import igr, meta  # noqa: E402
from vatutor.experiments.lecture09 import cpu_seconds, surface_of  # noqa: E402


def per_call(fn, repeats: int) -> float:
    fn()                                        # warm-up
    t = cpu_seconds()
    for _ in range(repeats):
        fn()
    return (cpu_seconds() - t) / repeats


def sphere(n: int, g: torch.Generator, batch: int = 1):
    x = torch.nn.functional.normalize(torch.randn(batch, n, 3, generator=g), dim=-1)
    return 0.5 * x, x, 2 * torch.rand(batch, n, 3, generator=g) - 1


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--points", type=int, default=1000)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    g = torch.Generator().manual_seed(0)
    s, n, free = sphere(a.points, g, 3)
    for hidden, layers in ((a.hidden, 3), (256, 5)):
        theta = meta.siren_init(3, hidden, layers, 0).requires_grad_(True)
        opt = torch.optim.Adam([theta], 1e-3)

        def step():
            opt.zero_grad()
            igr.igr_loss(lambda x: meta.siren_sdf(theta, x, hidden, layers), s[0], n[0], free[0]).backward()
            opt.step()
        print(f"IGR Adam step, SIREN {layers} x {hidden}, {a.points} + {a.points} points: "
              f"{1000 * per_call(step, a.steps):.1f} ms")
    phi = meta.siren_init(3, a.hidden, 3, 0)
    t = per_call(lambda: meta.reptile_step(phi, s[:2], n[:2], free[:2], 5, 1e-3, 0.5, a.hidden, 3), 2)
    print(f"Reptile iteration (2 subjects x 5 inner steps): {t:.3f} s")
    hyper = meta.PoseHyperNet(phi, 4, a.hidden, 3, rank=4)
    codes = torch.rand(3, 4, generator=g)
    opt = torch.optim.Adam(hyper.parameters(), 1e-3)
    per = a.points // 3

    def hyper_step():
        opt.zero_grad()
        igr.igr_loss(lambda x: meta.hyper_sdf(hyper, codes, x), s[:, :per], n[:, :per], free[:, :per]).backward()
        opt.step()
    print(f"hypernetwork step, 3 frames x {per} points: {1000 * per_call(hyper_step, a.steps):.1f} ms")
    t = per_call(lambda: surface_of(lambda x: meta.siren_sdf(phi, x, a.hidden, 3)), 2)
    print(f"surface extraction (48^3, 8000 projected points): {t:.2f} s")


if __name__ == "__main__":
    main()
