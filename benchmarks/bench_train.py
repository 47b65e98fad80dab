"""Speed and memory of the paper loop (one env step + one gradient step per iteration). Prints JSON.

    python benchmarks/bench_train.py                       # the full paper preset: 15,000 iterations
    python benchmarks/bench_train.py --iterations 2000 --world circular_corridor
    python benchmarks/bench_train.py --iterations 1500 --under-load --threads 1 2

split_s: seconds in collection (env step + CNN + policy), replay sampling, the gradient update,
evaluation (Q of the state set, test episodes) and checkpointing, as the trainer measures them.
peak_rss_mb: the largest resident set size of a measured run.

``--under-load`` measures each thread count twice, in turn: on the machine as it is ("quiet"),
then beside one ordinary CPU-bound process that this bench starts and stops itself (a Python
busy loop, the kind of neighbour a shared laptop or CI runner has); ``load_ratio`` is the loaded
rate over the quiet one. Each measurement runs in a fresh process.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile

from torchrl_explore.control.recipe import DEFAULT_THREADS

BUSY_LOOP = "while True:\n    pass"


def measure(world: str, preset_name: str, iterations: int, threads: int, perception: str | None,
            hidden: tuple[int, ...] | None) -> dict:
    """One training run in this process; its rate, phase split and peak memory."""
    import resource

    from torchrl_explore.control.config import preset
    from torchrl_explore.control.recipe import run_recipe

    with tempfile.TemporaryDirectory() as tmp:
        overrides = {"iterations": iterations, **({"hidden": tuple(hidden)} if hidden else {})}
        result = run_recipe(preset(preset_name, **overrides), world, os.path.join(tmp, "run"),
                            perception=perception, threads=threads)
    return {
        "torch_threads": threads,
        "iterations": result.iterations,
        "seconds": round(result.seconds, 1),
        "iterations_per_s": round(result.iterations / result.seconds, 1),
        "split_s": {k: round(v, 2) for k, v in result.timings.items()},
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


def _in_fresh_process(args, threads: int) -> dict:
    call = (f"measure({args.world!r}, {args.preset!r}, {args.iterations}, {threads}, {args.perception!r}, "
            f"{tuple(args.hidden) if args.hidden else None!r})")
    code = f"import json, sys; sys.path.insert(0, {os.path.dirname(__file__)!r}); from bench_train import measure; " \
           f"print('RESULT' + json.dumps({call}))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(result.stderr[-1500:])
    return json.loads([line for line in result.stdout.splitlines() if line.startswith("RESULT")][-1][6:])


def _beside_a_busy_process(run):
    busy = subprocess.Popen([sys.executable, "-c", BUSY_LOOP])
    try:
        return run()
    finally:
        busy.kill()
        busy.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--world", default="straight_corridor")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--iterations", type=int, default=15_000)
    parser.add_argument("--perception", help="perception checkpoint (default: the shipped weights)")
    parser.add_argument("--threads", type=int, nargs="+", default=[DEFAULT_THREADS],
                        help=f"torch threads, one measurement each (default {DEFAULT_THREADS}, the recipes')")
    parser.add_argument("--hidden", type=int, nargs=3, help="control network hidden sizes (default: the preset's)")
    parser.add_argument("--under-load", action="store_true",
                        help="also measure beside one CPU-bound process this bench starts (see above)")
    args = parser.parse_args()
    runs = []
    for threads in args.threads:
        quiet = _in_fresh_process(args, threads)
        entry = {"quiet": quiet}
        if args.under_load:
            loaded = _beside_a_busy_process(lambda: _in_fresh_process(args, threads))
            entry["loaded"] = loaded
            entry["load_ratio"] = round(loaded["iterations_per_s"] / quiet["iterations_per_s"], 3)
        runs.append(entry)
    print(json.dumps({
        "benchmark": "train",
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "world": args.world,
        "preset": args.preset,
        "runs": runs,
    }, indent=2))


if __name__ == "__main__":
    main()
