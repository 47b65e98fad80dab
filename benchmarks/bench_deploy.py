"""Latency of driving a robot: DepthPolicy per frame on one core, and the DDS node frame in -> Twist out. JSON.

    python benchmarks/bench_deploy.py [--frames 300] [--node-frames 200] [--policy circular_corridor]

depth_policy: ``DepthPolicy(image)`` on raw REP 118 images of simulator frames (drawn at the camera's
resolution by repeating each pixel), one torch thread, this process pinned to one CPU: per-frame
median and p90, in ms, for 640x480 16UC1 (the target: <= 5 ms median), 640x480 32FC1, 320x240 and
160x120 16UC1; and for 640x480 16UC1 its two halves, ``frame`` (decode, crop, block means) and
``act`` (perception CNN and Q-value net). The settings run in turn, ``--rounds`` times; the round
with the lowest median is reported, with every round's median beside it.

node: ``torchrl-explore drive``'s node in a child process pinned to another CPU, all DDS traffic on
loopback (``CYCLONEDDS_URI`` = the loopback configuration), fed 640x480 16UC1 frames one at a time
by a simulated camera in this process: ``round_trip`` is the robot's view (frame written -> its
TwistStamped received, best-effort image over UDP loopback included), ``in_node`` the node's own
(woken by the frame -> Twist written: take and deserialise, policy, write).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import random
import time

import numpy as np

from torchrl_explore.deploy import DeployError, DepthPolicy
from torchrl_explore.deploy.policy import image_of_array
from torchrl_explore.datasets.messages import depth_to_mm
from torchrl_explore.envs import CorridorEnv


def sim_frames(n: int, seed: int = 0) -> list[np.ndarray]:
    """``n`` 120 x 160 frames (metres) from random points of the circular corridor's route."""
    env = CorridorEnv("circular_corridor")
    rng = np.random.default_rng(seed)
    try:
        out = []
        for _ in range(n):
            x, y, yaw = env.route.point_at(float(rng.uniform(0, env.route.length)))
            out.append(env.reset(options={"pose": (x, y, yaw + float(rng.uniform(-0.5, 0.5)))})[0]["depth"])
        return out
    finally:
        env.close()


def enlarge(depth: np.ndarray, k: int) -> np.ndarray:
    return np.repeat(np.repeat(depth, k, axis=0), k, axis=1)


def stats_ms(seconds: list[float]) -> dict:
    ms = 1e3 * np.asarray(seconds)
    return {"median": round(float(np.median(ms)), 3), "p90": round(float(np.percentile(ms, 90)), 3),
            "n": len(ms)}


def per_frame(fn, inputs, warmup: int = 10) -> dict:
    """Median / p90 ms of ``fn`` over ``inputs`` (cycled), after ``warmup`` untimed calls."""
    for x in inputs[:warmup]:
        fn(x)
    times = []
    for x in inputs:
        t0 = time.perf_counter()
        fn(x)
        times.append(time.perf_counter() - t0)
    return stats_ms(times)


def pin(cpu: int | None) -> int | None:
    """Pin this process to one CPU (None: leave it) and one torch thread; returns the CPU."""
    import torch

    torch.set_num_threads(1)
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    return cpu


def bench_depth_policy(policy: DepthPolicy, frames: list[np.ndarray], n: int, rounds: int) -> dict:
    mm = [depth_to_mm(f) for f in frames]
    cycle = [mm[i % len(mm)] for i in range(n)]
    images = {
        "640x480_16UC1": [image_of_array(enlarge(m, 4)) for m in cycle],
        "640x480_32FC1": [image_of_array(enlarge(m.astype(np.float32) / 1000, 4)) for m in cycle],
        "320x240_16UC1": [image_of_array(enlarge(m, 2)) for m in cycle],
        "160x120_16UC1": [image_of_array(m) for m in cycle],
    }
    big = images["640x480_16UC1"]
    small = [policy.frame(image) for image in big]
    settings = {name: (policy, batch) for name, batch in images.items()}
    settings |= {"640x480_16UC1_frame": (policy.frame, big), "640x480_16UC1_act": (policy.act, small)}
    runs = {name: [] for name in settings}
    for _ in range(rounds):  # settings in turn, so that a burst of other load does not hit just one
        for name, (fn, inputs) in settings.items():
            runs[name].append(per_frame(fn, inputs))
    # The least disturbed round of each: on a shared machine a round can be much slower for
    # reasons of its own; every round's median is kept beside it.
    return {name: min(rs, key=lambda r: r["median"]) | {"round_medians": [r["median"] for r in rs]}
            for name, rs in runs.items()}


def _node_process(policy_file: str, domain: int, cpu: int | None, ready, done, results) -> None:
    """The child: a DriveNode until ``done`` is set; its per-frame in-node latencies go to ``results``."""
    import threading

    from torchrl_explore.deploy.node import DriveNode

    pinned = pin(cpu)
    node = DriveNode(DepthPolicy(policy_file), domain_id=domain, stamped=True)
    ready.set()
    stop = threading.Event()
    threading.Thread(target=lambda: (done.wait(), stop.set()), daemon=True).start()
    stats = node.run(stop)
    results.put({"cpu": pinned, "latencies_ms": stats.latencies_ms, "dropped": stats.dropped})


def bench_node(policy_file: str, frames: list[np.ndarray], n: int, cpu: int | None) -> dict:
    from torchrl_explore.deploy.dds import LOOPBACK_CONFIG
    from torchrl_explore.deploy.sim_robot import RobotLink, depth_image

    os.environ["CYCLONEDDS_URI"] = LOOPBACK_CONFIG  # before any participant; the child inherits it
    domain = random.SystemRandom().randint(100, 232)
    ctx = multiprocessing.get_context("spawn")
    ready, done, results = ctx.Event(), ctx.Event(), ctx.Queue()
    child = ctx.Process(target=_node_process, args=(policy_file, domain, cpu, ready, done, results))
    child.start()
    try:
        link = RobotLink(domain, stamped=True)
        if not ready.wait(120) or not link.connected(60):
            raise RuntimeError("the node did not come up")
        images = [depth_image(enlarge(frames[i % len(frames)], 4).astype(np.float32), 1000 * (i + 1))
                  for i in range(n + 10)]
        round_trips, lost = [], 0
        for i, image in enumerate(images):
            stamp = 1000 * (i + 1)
            t0 = time.perf_counter()
            link.publish(image)
            got = [t for _, t in link.commands(timeout=1.0) if t == stamp]
            if not got:
                lost += 1  # a best-effort frame lost on the way, or a late answer: not timed
                continue
            if i >= 10:  # warm-up
                round_trips.append(time.perf_counter() - t0)
    finally:
        done.set()
        child_stats = results.get(timeout=30) if child.is_alive() or not results.empty() else None
        child.join(timeout=30)
    in_node = child_stats["latencies_ms"][10:] if child_stats else []
    return {"frame": "640x480_16UC1", "round_trip_ms": stats_ms(round_trips),
            "in_node_ms": {"median": round(float(np.median(in_node)), 3),
                           "p90": round(float(np.percentile(in_node, 90)), 3), "n": len(in_node)} if in_node else None,
            "frames_lost_or_late": lost, "node_cpu": child_stats["cpu"] if child_stats else None}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", default="circular_corridor", help="policy file or shipped name")
    parser.add_argument("--frames", type=int, default=300, help="timed frames per DepthPolicy setting")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of the DepthPolicy timings; the best is kept")
    parser.add_argument("--node-frames", type=int, default=200, help="timed frames through the node (0: skip)")
    args = parser.parse_args()

    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_setaffinity") else [None]
    cpu = pin(cpus[0])
    policy = DepthPolicy(args.policy)
    frames = sim_frames(30)
    report = {
        "policy": str(policy.policy_file),
        "depth_policy_ms": bench_depth_policy(policy, frames, args.frames, args.rounds),
        "depth_policy_cpu": cpu,
        "target_median_ms_640x480_16UC1": 5.0,
    }
    if args.node_frames:
        try:
            report["node"] = bench_node(str(policy.policy_file), frames, args.node_frames, cpus[1 % len(cpus)])
        except DeployError as exc:  # cyclonedds not installed
            report["node"] = f"skipped: {exc}"
    report["machine"] = {"cpus": os.cpu_count(), "load_average": [round(x, 2) for x in os.getloadavg()],
                         "python": platform.python_version(), "processor": platform.processor() or platform.machine()}
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
