"""CPU seconds, wall time and peak memory of every lecture, solved and unsolved, against its budget.

    python benchmarks/bench_lectures.py [NAMES...] [--mode both|solved|unsolved] [--threads N] [--out DIR]

Runs each lecture headless in a fresh kernel with one torch thread, as on
mybinder.org's single CPU, unsolved (the student version) and solved (every
exercise does its work), and prints one row per lecture and mode: CPU seconds
of the kernel and its children (user + system), their share of the lecture's
CPU budget, wall time (which grows with the machine's load and is not judged)
and peak memory (kernel + children). A lecture is flagged OVER BUDGET past
80 % of its CPU seconds or past 1.0 GB (vatutor.runner.LectureResult.over_budget);
a flagged or failing lecture is named in a banner and the exit code is 1.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from vatutor.runner import CPU_HEADROOM, resolve, run_lectures  # noqa: E402


def verdict(result) -> str:
    """'ok', or what went wrong in capitals so it stands out in a log."""
    if not result.ok:
        where = f" in cell {result.failed_cell}" if result.failed_cell is not None else ""
        return f"FAILED{where}"
    over = result.over_budget()
    return "OVER BUDGET: " + "; ".join(over) if over else "ok"


def table(results) -> str:
    """lecture | mode | CPU s | budget s | share | wall s | peak MB | limit MB | verdict."""
    rows = [("lecture", "mode", "cpu s", "budget s", "cpu/budget", "wall s", "peak MB", "limit MB", "verdict")]
    for r in results:
        peak = "?" if r.peak_bytes is None else f"{r.peak_bytes / 2**20:.0f}"
        cpu = "?" if r.cpu_seconds is None else f"{r.cpu_seconds:.1f}"
        share = "?" if r.cpu_fraction is None else f"{r.cpu_fraction:.0%}"
        rows.append((r.name, r.mode, cpu, f"{r.budget.seconds:g}", share, f"{r.seconds:.1f}", peak,
                     f"{r.budget.memory_limit_bytes / 2**20:.0f}", verdict(r)))
    widths = [max(len(row[k]) for row in rows) for k in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", help="lectures (default: all)")
    parser.add_argument("--mode", choices=("both", "solved", "unsolved"), default="both",
                        help="which versions to run (default: both)")
    parser.add_argument("--unsolved", action="store_true", help="the same as --mode unsolved")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (Binder: 1 CPU)")
    parser.add_argument("--out", type=Path, default=None,
                        help="keep the executed notebooks in this folder (default: a temporary one)")
    args = parser.parse_args(argv)
    try:
        paths = resolve(args.names)
    except LookupError as e:
        print(e, file=sys.stderr)
        return 2
    mode = "unsolved" if args.unsolved else args.mode
    modes = {"both": (False, True), "solved": (True,), "unsolved": (False,)}[mode]
    threads = str(args.threads)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        for path in paths:
            for solved in modes:
                results += run_lectures([path], solved=solved, out=out, progress=False,
                                        env={"OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads})
                print(f"  {results[-1].describe().splitlines()[0]}", file=sys.stderr, flush=True)
    print(f"headless lecture runs ({mode}, {threads} torch thread(s)); judged by CPU seconds "
          f"(<= {CPU_HEADROOM:.0%} of the budget) and peak memory")
    print(table(results))
    bad = [r for r in results if verdict(r) != "ok"]
    if bad:
        print("\n" + "!" * 72)
        print(f"!! {len(bad)} of {len(results)} run(s) failed or are OVER BUDGET: "
              + ", ".join(f"{r.name} ({r.mode})" for r in bad))
        for r in bad:
            if r.error:
                print(f"!! {r.name}: " + r.error.replace("\n", "\n!!   "))
        print("!" * 72)
        return 1
    print(f"all {len(results)} run(s) within budget")
    return 0


if __name__ == "__main__":
    sys.exit(main())
