"""Throughput with more simulator workers: processes (AsyncEnvPool) and Ray. Prints JSON.

    python benchmarks/bench_scale.py                              # 1 and 2 workers, process and Ray
    python benchmarks/bench_scale.py --workers 1 2 4 --steps 2000 --backends process
    python benchmarks/bench_scale.py --envs-per-worker 1 4 --repeats 3 --backends process
    python benchmarks/bench_scale.py --learning 3000              # + test scores after 3000 gradient steps

Each layout is measured in a fresh process (so that peak memory is its own), ``--repeats`` rounds.
The machine's speed drifts (other jobs, a virtual machine's host), and a speedup is only as good as
the single-worker rate it is divided by, so within a round every other layout is measured between
two measurements of the single worker (1, 2x1, 1, 2x4, 1, ...) and compared with their mean; right
before it, ``parallel_ceiling``: what two CPU-bound processes get over one at that moment (2.0 on
two free cores, less where other jobs run or the host lends less). Each speedup is reported beside
its ceiling (``env_speedup_vs_1`` and ``parallel_ceiling`` per round), with the range and median
over the rounds: read a speedup against its ceiling, not alone.

Per measurement:

- ``env_steps_per_s``: the trainer's collector alone (env step, frozen CNN, policy) over
  ``--steps`` frames, after a warm-up.
- ``updates_per_s``: the trainer itself for ``--steps`` iterations (one env frame and one
  gradient step each), counting collection, sampling and updates (``split_s``) but not the
  test episodes and checkpoints, which do not depend on the layout.
- ``cpu_ms_per_frame``: CPU time per frame of the main process (CNN, policy, collector) and
  of all workers together (simulation): on a shared machine these move less than the rates.
- ``host_cpu``: the shares of the machine's cores that were busy, idle and stolen (a virtual
  machine waiting for its host) while the collector ran: a rate measured with much stolen time
  says more about the other tenants than about the layout.
- ``peak_rss_mb``: the main process's peak resident set, and the largest simulator worker's
  (AsyncEnvPool children) or Ray collector actor's.

``--learning N`` also trains the tuned preset for N iterations with each number of workers
(process backend) and reports the greedy test scores: runs with workers compare at the same
number of gradient steps, since each frame is one gradient step whatever the layout.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from torchrl_explore.control import run_folder
from torchrl_explore.control.collection import Scale, make_collector
from torchrl_explore.control.config import preset
from torchrl_explore.control.network import make_actor, make_exploration_policy
from torchrl_explore.control.recipe import run_recipe as train
from torchrl_explore.control.train_env import TrainEnv
from torchrl_explore.worlds import world_specs

WARMUP_FRAMES = 20


def measure(backend: str, workers: int, envs_per_worker: int, steps: int, world: str, threads: int) -> dict:
    """One layout's collection and training throughput and memory (run in its own process)."""
    torch.set_num_threads(threads)
    scale = Scale(workers, "local" if backend == "ray" else None, envs_per_worker)
    config = preset("paper", iterations=steps, q_every=steps, test_every=steps, test_episodes=1,
                    test_max_steps=5, checkpoint_every=steps, eval_states=4)
    policy, _ = make_exploration_policy(make_actor(config.hidden), config)
    make_env = TrainEnv(run_folder.env_world(world_specs(world)), None, config.env)
    env = make_env() if scale.in_process else None
    if env is not None:
        env.set_seed(0)
    collector = make_collector(make_env, policy, scale, env=env, seed=0, init_random_frames=0, device="cpu")
    frames, start = 0, None
    for data in collector:
        frames += data.numel()
        if start is None and frames >= WARMUP_FRAMES:
            frames, start = 0, time.perf_counter()
            main_cpu, worker_cpu = time.process_time(), _cpu_s(_worker_pids(scale.ray is not None))
            host = _host_cpu_ticks()
        elif start is not None and frames >= steps:
            break
    env_steps_per_s = frames / (time.perf_counter() - start)
    cpu_ms_per_frame = {"main": round(1000 * (time.process_time() - main_cpu) / frames, 2),
                        "workers": round(1000 * (_cpu_s(_worker_pids(scale.ray is not None)) - worker_cpu) / frames, 2)}
    host_cpu = _shares(host, _host_cpu_ticks())
    actor_rss = _ray_actor_peak_rss_mb() if scale.ray else None
    collector.shutdown()

    with tempfile.TemporaryDirectory() as tmp:
        result = train(config, world, Path(tmp) / "run", progress=False, threads=threads, scale=scale)
    learner_s = sum(result.timings[k] for k in ("collect", "sample", "update"))
    worker_rss = actor_rss if scale.ray else (
        resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024 if workers > 1 else None)
    return {
        "backend": backend,
        "workers": workers,
        "simulators": scale.simulators,
        "env_steps_per_s": round(env_steps_per_s, 1),
        "cpu_ms_per_frame": cpu_ms_per_frame,
        "host_cpu": host_cpu,
        "updates_per_s": round(result.iterations / learner_s, 1),
        "split_s": {k: round(v, 2) for k, v in result.timings.items()},
        "peak_rss_mb": {"main": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
                        "largest_worker": None if worker_rss is None else round(worker_rss, 1)},
    }


def _worker_pids(ray: bool) -> list[int]:
    """The simulator processes: the AsyncEnvPool's children, or this machine's Ray collector actors."""
    if not ray:
        return [p.pid for p in multiprocessing.active_children()]
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and b"Collector" in (proc / "cmdline").read_bytes().split(b"\0")[0]:
                pids.append(int(proc.name))
        except OSError:
            continue
    return pids


def _cpu_s(pids: list[int]) -> float:
    """User + system CPU seconds of these processes so far (CPU time, unlike wall time, is
    little changed by other jobs on the machine)."""
    total = 0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += int(fields[11]) + int(fields[12])  # utime, stime (clock ticks)
    return total / os.sysconf("SC_CLK_TCK")


def _host_cpu_ticks() -> list[int] | None:
    """The machine's CPU ticks so far (``/proc/stat``: user, nice, system, idle, iowait, irq,
    softirq, steal); None off Linux."""
    try:
        return [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    except (OSError, ValueError):
        return None


def _shares(before: list[int] | None, after: list[int] | None) -> dict | None:
    """How the machine's cores spent the window: busy (anyone's work), idle, and stolen (a
    virtual machine's cores waiting for the host, which other tenants' load causes: a parallel
    layout suffers it most, so it is reported beside every rate)."""
    if before is None or after is None:
        return None
    d = [b - a for a, b in zip(before, after)]
    total = sum(d) or 1
    return {"busy": round((d[0] + d[1] + d[2] + d[5] + d[6]) / total, 3),
            "idle": round((d[3] + d[4]) / total, 3), "steal": round(d[7] / total, 3)}


def _ray_actor_peak_rss_mb() -> float | None:
    """The largest peak RSS (VmHWM) of this machine's Ray collector actor processes."""
    peaks = []
    for pid in _worker_pids(ray=True):
        try:
            status = Path(f"/proc/{pid}/status").read_text()
        except OSError:
            continue
        peaks.append(int(status.split("VmHWM:")[1].split()[0]) / 1024)
    return max(peaks, default=None)


def learning(workers: int, iterations: int, world: str, threads: int, seed: int) -> dict:
    """Greedy test scores of the tuned preset after ``iterations`` frames = gradient steps."""
    config = preset("tuned", iterations=iterations)
    with tempfile.TemporaryDirectory() as tmp:
        result = train(config, world, Path(tmp) / "run", seed=seed, progress=False, threads=threads,
                       scale=Scale(workers))
        scores = run_folder.read_metrics(result.run_dir)["eval/test_score"]
    return {"workers": workers, "seed": seed, "iterations": result.iterations, "seconds": round(result.seconds, 1),
            "test_scores": dict(zip(scores[0], [round(s, 1) for s in scores[1]]))}


_BUSY = "import time; s, x = time.perf_counter(), 0\nfor i in range({n}): x += i * i\nprint(time.perf_counter() - s)"


def parallel_ceiling(n: int = 20_000_000) -> float:
    """What 2 processes can get over 1 on this machine right now: the throughput ratio of one
    CPU-bound loop (pure-Python arithmetic, in a bare interpreter) run twice at once against the
    same loop run alone just before and just after (their mean: one lone run, disturbed, once gave
    2.33, more than two cores can). 2.0 on 2 free cores; less when the host of a virtual machine
    lends fewer (stolen time) or other jobs run. Measured right before each comparison, so that
    every speedup can be read against what the machine gave at the time."""
    def run(copies: int) -> float:
        procs = [subprocess.Popen([sys.executable, "-c", _BUSY.format(n=n)], stdout=subprocess.PIPE, text=True)
                 for _ in range(copies)]
        return max(float(p.communicate()[0]) for p in procs)
    alone_before, together, alone_after = run(1), run(2), run(1)
    return round((alone_before + alone_after) / together, 2)


def _in_subprocess(*args: str) -> dict:
    out = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True, check=False)
    if out.returncode != 0:
        return {"args": list(args), "error": (out.stderr.strip().splitlines() or ["?"])[-1]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--envs-per-worker", type=int, nargs="+", default=[Scale.envs_per_worker],
                        help="simulators per worker process (process backend)")
    parser.add_argument("--backends", nargs="+", choices=("process", "ray"), default=["process", "ray"])
    parser.add_argument("--steps", type=int, default=1000, help="frames per measurement (collection and training)")
    parser.add_argument("--repeats", type=int, default=3, help="rounds of all layouts, in turn")
    parser.add_argument("--world", default="circular_corridor")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads of the main process (1: the simulators need the other cores)")
    parser.add_argument("--learning", type=int, metavar="ITERATIONS",
                        help="also compare test scores after this many iterations, per number of workers")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds of the --learning runs")
    parser.add_argument("--one", nargs=3, metavar=("BACKEND", "WORKERS", "ENVS_PER_WORKER"), help=argparse.SUPPRESS)
    parser.add_argument("--one-learning", type=int, metavar="WORKERS", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(measure(args.one[0], int(args.one[1]), int(args.one[2]), args.steps, args.world,
                                 args.threads)))
        return
    if args.one_learning:
        print(json.dumps(learning(args.one_learning, args.learning, args.world, args.threads, args.seeds[0])))
        return

    load_at_start = [round(x, 2) for x in os.getloadavg()]  # other jobs on the machine skew every number
    common = ["--steps", str(args.steps), "--world", args.world, "--threads", str(args.threads)]
    layouts, skipped = [], []
    for backend in args.backends:
        if backend == "ray":
            try:
                import ray  # noqa: F401
            except ImportError:
                skipped.append({"backend": "ray", "skipped": "ray is not installed: pip install 'torchrl_explore[ray]'"})
                continue
        for n in args.workers:
            # one simulator per Ray collector; envs per worker mean nothing for the single process
            per_worker = [1] if backend == "ray" or n == 1 else args.envs_per_worker
            layouts += [(backend, n, k) for k in per_worker]
    rounds = [_round(layouts, common) for _ in range(args.repeats)]
    ceilings = [c for r in rounds for c in r["ceilings"].values()]
    report = {
        "benchmark": "scale",
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "load_average_at_start": load_at_start,
        "world": args.world,
        "steps": args.steps,
        "torch_threads": args.threads,
        "repeats": args.repeats,
        "parallel_ceiling": ceilings,
        "parallel_ceiling_median": statistics.median(ceilings) if ceilings else None,
        "layouts": [_summary(i, layouts, rounds) for i in range(len(layouts))] + skipped,
    }
    if args.learning:
        report["learning"] = [_in_subprocess("--one-learning", str(n), "--learning", str(args.learning),
                                             "--seeds", str(seed), *common)
                              for seed in args.seeds for n in args.workers]
    print(json.dumps(report, indent=2))


def _round(layouts: list[tuple], common: list[str]) -> dict:
    """One round: each backend's single worker, then each of its other layouts between the machine's
    parallel ceiling and a new single-worker measurement: 1, (ceiling, 2x1, 1), (ceiling, 2x4, 1), ...

    Returns ``records`` (layout index -> its record; a single worker's holds every measurement of
    it in ``runs``), ``baselines`` (layout index -> the single-worker records just before and after
    it) and ``ceilings`` (layout index -> the parallel ceiling measured right before it).
    """
    def measure(layout: tuple) -> dict:
        b, n, k = layout
        return _in_subprocess("--one", b, str(n), str(k), *common)

    records, baselines, ceilings = {}, {}, {}
    for backend in dict.fromkeys(b for b, _, _ in layouts):
        indices = [i for i, (b, _, _) in enumerate(layouts) if b == backend]
        base = next((i for i in indices if layouts[i][1] == 1), None)
        previous = measure(layouts[base]) if base is not None else None
        runs = [previous] if previous else []
        for i in indices:
            if i == base:
                continue
            if base is not None:
                ceilings[i] = parallel_ceiling()
            records[i] = measure(layouts[i])
            if base is not None:
                after = measure(layouts[base])
                baselines[i], previous = [previous, after], after
                runs.append(after)
        if base is not None:
            records[base] = {**runs[0], "runs": runs}
    return {"records": records, "baselines": baselines, "ceilings": ceilings}


def _summary(i: int, layouts: list[tuple], rounds: list[dict]) -> dict:
    """Layout ``i`` over the rounds: its first round's record, each round's rate, and for a layout
    with a single-worker base its speedup over the mean of the two base measurements around it,
    beside the parallel ceiling measured right before it; medians and ranges over the rounds.
    Rounds where it or a base around it failed are left out and their errors listed (``errors``)."""
    def ok(record: dict) -> bool:
        return "env_steps_per_s" in record

    # a round whose measurement (or a baseline around it) failed is left out, its error kept
    errors = [r for rnd in rounds for r in [rnd["records"][i], *rnd["records"][i].get("runs", []),
                                            *rnd["baselines"].get(i, [])] if not ok(r)]
    rounds = [rnd for rnd in rounds if ok(rnd["records"][i]) and all(map(ok, rnd["baselines"].get(i, [])))]
    if not rounds:
        return errors[0]
    records = [r["records"][i] for r in rounds]
    every = [run for r in records for run in r.get("runs", [r]) if ok(run)]
    summary = {**{k: v for k, v in records[0].items() if k != "runs"}, **({"errors": errors} if errors else {})}
    if "runs" in records[0]:  # a single worker: all its measurements, each round's in turn
        summary["env_steps_per_s"] = [run["env_steps_per_s"] for run in every]
        summary["updates_per_s"] = [run["updates_per_s"] for run in every]
        summary["host_cpu"] = [run["host_cpu"] for run in every]
    else:
        summary["env_steps_per_s"] = [r["env_steps_per_s"] for r in records]
        summary["updates_per_s"] = [r["updates_per_s"] for r in records]
        summary["host_cpu"] = [r["host_cpu"] for r in records]
    summary["env_steps_per_s_median"] = statistics.median(summary["env_steps_per_s"])
    summary["updates_per_s_median"] = statistics.median(summary["updates_per_s"])
    if all(i in r["baselines"] for r in rounds):
        bases = [r["baselines"][i] for r in rounds]
        base_env = [statistics.mean(b["env_steps_per_s"] for b in pair) for pair in bases]
        base_updates = [statistics.mean(b["updates_per_s"] for b in pair) for pair in bases]
        summary["baseline_env_steps_per_s"] = [round(x, 1) for x in base_env]
        summary["parallel_ceiling"] = [r["ceilings"][i] for r in rounds]
        speedups = [round(r["env_steps_per_s"] / b, 2) for r, b in zip(records, base_env)]
        summary["env_speedup_vs_1"] = speedups
        summary["env_speedup_vs_1_median"] = statistics.median(speedups)
        summary["env_speedup_vs_1_range"] = [min(speedups), max(speedups)]
        summary["updates_speedup_vs_1_median"] = statistics.median(
            round(r["updates_per_s"] / b, 2) for r, b in zip(records, base_updates))
    return summary


if __name__ == "__main__":
    main()
