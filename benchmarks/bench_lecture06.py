"""What learning forward skinning costs (lecture 06): training steps, root search, backward memory.

    python benchmarks/bench_lecture06.py [--steps S] [--points N] [--threads T]

Measured in one run (wall seconds, one torch thread by default):

- one training step of ``train_forward_skinning`` (mean over S steps, after a
  warm-up), with learned MLP weights and with the body's true voxel weights,
  and the share of a step spent in the root search
  (``ForwardSkinning.correspondences``) against the rest (implicit
  correction, networks, loss, backward, Adam);
- the bytes autograd keeps for the backward pass (``unrolling_study``,
  float64 body problem, N points) of the implicit gradient and of
  backpropagating through 5 / 10 / 20 / 50 unrolled Broyden steps;
- the process's peak RSS (VmHWM, or resource.getrusage) of one forward + backward at
  50 steps, implicit vs unrolled, each in its own subprocess that loads the
  same saved problem, and its growth over the peak before the forward pass.

Prints ratios; timings depend on the machine and are never asserted.
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

import torch  # noqa: E402

from vatutor import rootfind, skinning as sk  # noqa: E402
from vatutor.experiments import lecture06 as E6  # noqa: E402
from vatutor.poses import split  # noqa: E402


def time_training(steps: int, learn_weights: bool, data, poses, space) -> dict:
    """Mean wall time of one training step and the part spent in ``correspondences``."""
    original = sk.ForwardSkinning.correspondences
    spent = [0.0]

    def timed(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return original(self, *args, **kwargs)
        finally:
            spent[0] += time.perf_counter() - start

    sk.train_forward_skinning(poses, steps=2, learn_weights=learn_weights, data=data, space=space,
                              progress=False)                                       # warm-up
    sk.ForwardSkinning.correspondences = timed
    try:
        start = time.perf_counter()
        sk.train_forward_skinning(poses, steps=steps, learn_weights=learn_weights, data=data, space=space,
                                  progress=False)
        total = time.perf_counter() - start
    finally:
        sk.ForwardSkinning.correspondences = original
    return {"step_s": total / steps, "search_share": spent[0] / total}


def peak_kb() -> int:
    """This process's peak RSS in kB: VmHWM from /proc (Linux), else getrusage's ru_maxrss.

    A child started by fork + exec inherits its parent's ru_maxrss (Linux keeps the
    larger of the two), so in a subprocess of a big parent ru_maxrss shows the parent's
    peak; VmHWM belongs to the child's own address space only."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def peak_rss_child(mode: str, problem_file: str, steps: int) -> dict:
    """In this (fresh) process: peak RSS before and after one forward + backward through the root.

    The problem is loaded from ``problem_file`` (saved by the parent), so that the
    peak is not set by building the body's voxel weights."""
    problem = torch.load(problem_file, weights_only=False)
    n_points = len(problem.canonical)
    gen = torch.Generator().manual_seed(2)
    x0 = problem.canonical + 0.02 * torch.randn(n_points, 3, generator=gen, dtype=torch.float64)
    params = {**problem.params, "w.grid": problem.params["w.grid"].clone().requires_grad_(True),
              "transforms": problem.params["transforms"].clone().requires_grad_(True)}
    g = E6.root_residual(problem, params)
    J0 = torch.linalg.inv(rootfind.row_jacobian(g, x0))
    before = peak_kb()
    if mode == "unrolled":
        x = rootfind.broyden_unrolled(g, x0, J0, steps)
    else:
        x_star = rootfind.broyden(g, x0, J0, steps, converged_below=1e-12, diverged_above=10.0).x
        x = rootfind.implicit_root(g, x_star)
    x.sum().backward()
    after = peak_kb()
    return {"before_kb": before, "peak_kb": after}


def peak_rss(mode: str, problem_file: str, steps: int, threads: int) -> dict:
    out = subprocess.run([sys.executable, __file__, "--child", mode, "--problem", problem_file,
                          "--threads", str(threads), "--unrolled-steps", str(steps)],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=20, help="training steps timed per variant")
    parser.add_argument("--points", type=int, default=1000, help="points of the memory study")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--unrolled-steps", type=int, default=50, help=argparse.SUPPRESS)
    parser.add_argument("--child", choices=("implicit", "unrolled"), help=argparse.SUPPRESS)
    parser.add_argument("--problem", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.child:
        print(json.dumps(peak_rss_child(args.child, args.problem, args.unrolled_steps)))
        return 0

    space = sk.canonical_space()
    poses = split("train", 8)
    data = sk.posed_training_data(poses, 2000, 0, space=space)
    print(f"lecture 06 costs ({args.threads} torch thread(s))")
    print(f"\none training step of train_forward_skinning (mean of {args.steps}; 2 poses x 256 points x 9 starts)")
    print(f"  {'weights':22s} {'step ms':>9s} {'root search':>12s} {'rest':>7s}")
    rows = {}
    for name, learn in (("learned MLP (3 x 64)", True), ("true voxel weights", False)):
        r = rows[name] = time_training(args.steps, learn, data, poses, space)
        print(f"  {name:22s} {r['step_s'] * 1e3:9.1f} {r['search_share']:11.0%} {1 - r['search_share']:7.0%}")
    mlp, voxel = rows.values()
    print(f"  learned / true step time: {mlp['step_s'] / voxel['step_s']:.2f}x")

    study = E6.unrolling_study(steps=(5, 10, 20, 50), n_points=args.points)
    print(f"\nbytes kept for backward, {args.points} points (float64, body field)")
    print(f"  {'steps':>5s} {'unrolled MB':>12s} {'implicit MB':>12s} {'unrolled / implicit':>20s} "
          f"{'unrolled grad err':>18s}")
    for k, r in study.items():
        print(f"  {k:5d} {r['unrolled_bytes'] / 1e6:12.2f} {r['implicit_bytes'] / 1e6:12.2f} "
              f"{r['unrolled_bytes'] / r['implicit_bytes']:19.1f}x {r['unrolled_error']:18.2e}")
    print(f"  growth 5 -> 50 steps: unrolled {study[50]['unrolled_bytes'] / study[5]['unrolled_bytes']:.1f}x, "
          f"implicit {study[50]['implicit_bytes'] / study[5]['implicit_bytes']:.2f}x")

    print(f"\npeak RSS of one forward + backward at 50 steps, {args.points} points (separate processes)")
    with tempfile.TemporaryDirectory() as tmp:
        problem_file = str(Path(tmp) / "problem.pt")
        torch.save(E6.root_problem("body", args.points), problem_file)
        rss = {mode: peak_rss(mode, problem_file, 50, args.threads) for mode in ("implicit", "unrolled")}
    for mode, r in rss.items():
        print(f"  {mode:9s} peak {r['peak_kb'] / 1024:8.1f} MB, growth over setup "
              f"{(r['peak_kb'] - r['before_kb']) / 1024:8.1f} MB")
    grow = {m: max(r["peak_kb"] - r["before_kb"], 1) for m, r in rss.items()}
    print(f"  unrolled / implicit: peak {rss['unrolled']['peak_kb'] / rss['implicit']['peak_kb']:.2f}x, "
          f"growth {grow['unrolled'] / grow['implicit']:.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
