"""Speed and memory of the paper loop (one env step + one gradient step per iteration). Prints JSON.

    python benchmarks/bench_train.py                       # the full paper preset: 15,000 iterations
    python benchmarks/bench_train.py --iterations 2000 --world circular_corridor

split_s: seconds in collection (env step + CNN + policy), replay sampling, the gradient update,
evaluation (Q of the state set, test episodes) and checkpointing, as the trainer measures them.
peak_rss_mb: the process's maximum resident set size.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import tempfile

from torchrl_explore.control.config import preset
from torchrl_explore.control.recipe import run_recipe as train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--world", default="straight_corridor")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--iterations", type=int, default=15_000)
    parser.add_argument("--perception", help="perception checkpoint (default: the shipped weights)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--hidden", type=int, nargs=3, help="control network hidden sizes (default: the preset's)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        overrides = {"iterations": args.iterations, **({"hidden": tuple(args.hidden)} if args.hidden else {})}
        result = train(preset(args.preset, **overrides), args.world, os.path.join(tmp, "run"),
                       perception=args.perception, progress=False, threads=args.threads)
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({
        "benchmark": "train",
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "torch_threads": args.threads,
        "world": args.world,
        "preset": args.preset,
        "iterations": result.iterations,
        "seconds": round(result.seconds, 1),
        "iterations_per_s": round(result.iterations / result.seconds, 1),
        "split_s": {k: round(v, 2) for k, v in result.timings.items()},
        "peak_rss_mb": round(peak_kb / 1024, 1),
    }, indent=2))


if __name__ == "__main__":
    main()
