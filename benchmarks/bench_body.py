"""Posing the body: vatutor vs smplx.lbs on the same arrays, and the asset's load time.

    python benchmarks/bench_body.py [--batch 64] [--repeat 20]

Prints the median wall time of one forward pass for a batch of poses with
vatutor.body.BodyModel and with smplx.lbs.lbs (zero pose blend shapes, the
same template, blend shapes, regressor and weights), and their ratio
(aim: <= 1.0), all measured in this one run.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402
from smplx.lbs import lbs as smplx_lbs  # noqa: E402

from vatutor.body import BodyModel  # noqa: E402
from vatutor.poses import in_distribution  # noqa: E402


def median_time(fn, repeat):
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args(argv)

    code = ("import time; t=time.perf_counter(); import vatutor.body as b; t1=time.perf_counter(); "
            "b.load(); print(t1-t, time.perf_counter()-t1)")
    imp, load = map(float, subprocess.run([sys.executable, "-c", code], capture_output=True,
                                          text=True, check=True).stdout.split())
    print(f"import vatutor.body (with torch): {imp:.2f} s; body.load(): {load * 1000:.0f} ms")

    body = BodyModel()
    pose = in_distribution(args.batch, seed=0)
    betas = torch.randn(args.batch, body.num_betas, generator=torch.Generator().manual_seed(0))
    posedirs = torch.zeros(23 * 9, body.num_vertices * 3)
    with torch.no_grad():
        ours = median_time(lambda: body(betas, pose), args.repeat)
        ref = median_time(lambda: smplx_lbs(betas, pose.reshape(args.batch, -1), body.v_template,
                                            body.shapedirs, posedirs, body.joint_regressor,
                                            body.parents, body.lbs_weights), args.repeat)
    print(f"posing {args.batch} bodies ({body.num_vertices} vertices, {body.num_joints} joints), "
          f"torch threads {torch.get_num_threads()}:")
    print(f"  vatutor BodyModel  {ours * 1000:8.1f} ms")
    print(f"  smplx.lbs          {ref * 1000:8.1f} ms   (with zero pose blend shapes)")
    print(f"  ratio vatutor / smplx = {ours / ref:.2f}  (aim <= 1.0)")


if __name__ == "__main__":
    main()
