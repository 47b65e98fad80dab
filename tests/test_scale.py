"""--workers and --ray: the same run, the same run folder, clear failures (control/collection.py)."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import train
import torch

from torchrl_explore.control import run_folder
from torchrl_explore.control.collection import Scale, WorkerError
from torchrl_explore.control.config import preset
from torchrl_explore.control.recipe import load_recipe
from torchrl_explore.perception.checkpoint import save_checkpoint
from torchrl_explore.perception.model import PerceptionNet

TINY = dict(iterations=40, hidden=(16, 8, 8), buffer_size=64, batch_size=8, learning_starts=8, q_every=10,
            test_every=20, test_episodes=2, test_max_steps=8, checkpoint_every=10, eval_states=4, eps_steps=40)
RECIPES = Path(__file__).resolve().parents[1] / "recipes"


@pytest.fixture(scope="module")
def perception(tmp_path_factory):
    torch.manual_seed(0)
    return str(save_checkpoint(tmp_path_factory.mktemp("perc") / "perception.pt", PerceptionNet()))


@pytest.fixture(scope="module")
def single_run(tmp_path_factory, perception):
    """The single-process run that the other layouts are compared with."""
    run = tmp_path_factory.mktemp("single") / "run"
    train(preset("paper", **TINY), "straight_corridor", run, seed=1, perception=perception)
    return run


def _files(run: Path) -> set[str]:
    """The run folder's layout: file names, with the replay deltas' numbering left out."""
    return {p.relative_to(run).as_posix() for p in run.rglob("*") if p.is_file() and p.parent.name != "replay"}


def _same_run_shape(run: Path, reference: Path) -> None:
    """Same files and the same logging schedule: iterations count frames, one gradient step each."""
    assert _files(run) == _files(reference)
    a, b = run_folder.read_metrics(run), run_folder.read_metrics(reference)
    assert a.keys() == b.keys()
    for key in ("train/loss", "train/epsilon", "eval/q_forward", "eval/test_score", "time/update"):
        assert a[key][0] == b[key][0], key
    assert (run / "checkpoints" / "latest").read_text() == "it_000040"


def test_two_workers_write_the_same_run_and_resume(tmp_path, perception, single_run):
    run = tmp_path / "run"
    # one simulator per worker: with 4 each, 40 frames end no episode, and the run has no episode scores
    two = Scale(workers=2, envs_per_worker=1)
    result = train(preset("paper", **TINY), "straight_corridor", run, seed=1, perception=perception,
                   scale=two)
    assert result.iterations == 40
    _same_run_shape(run, single_run)
    assert len(run_folder.read_metrics(run)["train/loss"][0]) == 40 - 8 + 1  # as many gradient steps as frames
    # a resume with workers starts new episodes and goes on logging where the checkpoint stopped
    assert train(None, None, run, resume=True, iterations=50, scale=two).iterations == 50
    assert run_folder.read_metrics(run)["train/loss"][0][-11:] == list(range(40, 51))


def test_pool_frames_chain_per_simulator(perception):
    """2 workers x 3 simulators: each frame's features are its simulator's previous next-features
    (the CNN ran once per frame), a finished episode continues from a reset frame under a new
    trajectory id, and random and policy frames (stacked together by the pool) hold one set of keys."""
    from torchrl_explore.control.collection import PoolCollector, iter_frames
    from torchrl_explore.control.network import make_actor, make_exploration_policy
    from torchrl_explore.control.train_env import TrainEnv

    config = preset("paper", **TINY)
    policy, _ = make_exploration_policy(make_actor(config.hidden), config)
    make_env = TrainEnv("straight_corridor", perception, config.env)
    scale = Scale(workers=2, envs_per_worker=3)
    collector = PoolCollector(make_env.simulator, make_env.transform(), policy, scale, seed=0,
                              init_random_frames=20, device="cpu")
    last, episodes, keys = {}, 0, set()
    try:
        for count, ([sim], frame) in enumerate(iter_frames(collector, scale)):
            keys.add(frozenset(frame.keys(True, True)))
            if sim in last:
                before = last[sim]
                if before["next", "done"].item():
                    episodes += 1
                    assert frame["collector", "traj_ids"] != before["collector", "traj_ids"]
                    assert not torch.equal(frame["features"], before["next", "features"])
                else:
                    assert frame["collector", "traj_ids"] == before["collector", "traj_ids"]
                    assert torch.equal(frame["features"], before["next", "features"])
            last[sim] = frame
            if count == 300:
                break
    finally:
        collector.shutdown()
    assert sorted(last) == list(range(6))
    assert episodes >= 3
    assert len(keys) == 1 and ("next", "features") in next(iter(keys)) and "depth" not in next(iter(keys))


def _kill_a_worker_at(iteration: int):
    def kill(it):
        if it == iteration:
            workers = mp.active_children()  # the AsyncEnvPool's simulator processes
            assert len(workers) == 2
            os.kill(workers[0].pid, signal.SIGKILL)
    return kill


def test_a_dead_worker_stops_the_run_with_its_checkpoint_intact(tmp_path, perception):
    run = tmp_path / "run"
    # found within 0.1 s, while the other worker's frames keep coming: a few iterations later
    with pytest.raises(WorkerError, match=r"worker \d \(pid \d+, killed by signal 9\) failed: .*stopped at iteration "
                                          r"(\d+), its last checkpoint \(it_0000([1-3])0\) is intact: resume with --resume"):
        train(preset("paper", **TINY), "straight_corridor", run, seed=1, perception=perception,
              scale=Scale(workers=2), on_iteration=_kill_a_worker_at(12))
    assert not (run / "policy.pt").exists()  # nothing written after the failure
    assert train(None, None, run, resume=True, scale=Scale(workers=2)).iterations == 40
    assert len(run_folder.read_metrics(run)["train/loss"][0]) == 40 - 8 + 1


def test_bad_scale_options_get_one_line_errors(tmp_path, monkeypatch):
    recipe = load_recipe("straight_corridor")
    for argv in (["--workers", "0"], ["--workers", "-2"]):
        with pytest.raises(ValueError, match="--workers must be a whole number >= 1"):
            recipe.main([*argv, "--out", str(tmp_path / "x")])
    monkeypatch.setitem(sys.modules, "ray", None)  # as if ray were not installed
    with pytest.raises(ValueError, match=r"install it with pip install 'torchrl_explore\[ray\]'"):
        recipe.main(["--ray", "--out", str(tmp_path / "x")])
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_recipe_with_workers_trains_and_resumes(tmp_path, perception):
    """As a user runs it (a subprocess): the spawned simulator workers must find the env ids."""
    tiny = ["--set", "hidden=[16,8,8]", "--set", "buffer_size=32", "--set", "batch_size=4", "--set",
            "learning_starts=4", "--set", "q_every=6", "--set", "test_every=12", "--set", "test_episodes=1",
            "--set", "test_max_steps=5", "--set", "checkpoint_every=6", "--set", "eval_states=2", "--no-plots"]
    out = tmp_path / "run"

    def run(*args):
        return subprocess.run([sys.executable, RECIPES / "circular_corridor.py", *map(str, args)],
                              capture_output=True, text=True, timeout=300)

    first = run("--iterations", "12", "--workers", "2", "--perception", perception, "--out", out, *tiny)
    assert first.returncode == 0, first.stderr[-2000:]
    assert "trained circular_corridor: 12 iterations" in first.stdout
    resumed = run("--resume", out, "--iterations", "16", "--workers", "2", "--no-plots")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "trained circular_corridor: 16 iterations" in resumed.stdout


def test_recipe_on_a_local_ray_cluster_writes_the_same_run(tmp_path, perception, single_run):
    pytest.importorskip("ray", reason="ray is an optional extra: pip install 'torchrl_explore[ray]'")
    run = tmp_path / "run"
    settings = [f"--set={key}={json.dumps(value)}" for key, value in TINY.items()]
    result = load_recipe("straight_corridor").main([*settings, "--seed", "1", "--perception", perception, "--workers",
                                                    "2", "--ray", "--no-plots", "--no-progress", "--out", str(run)])
    assert result.iterations == 40
    _same_run_shape(run, single_run)


def test_bench_scale_reports_each_layout_against_one_process():
    bench = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_scale.py"
    done = subprocess.run([sys.executable, str(bench), "--backends", "process", "--workers", "1", "2",
                           "--envs-per-worker", "2", "--steps", "30", "--repeats", "1", "--world", "straight_corridor"],
                          capture_output=True, text=True, check=True, timeout=600)
    report = json.loads(done.stdout[done.stdout.index("{"):])
    single, pool = report["layouts"]
    assert 0 < report["parallel_ceiling_median"] <= 2.5 and len(report["parallel_ceiling"]) == 1
    assert pool["parallel_ceiling"] == report["parallel_ceiling"]  # measured right before the pool
    assert (single["simulators"], pool["simulators"]) == (1, 4)
    assert len(single["env_steps_per_s"]) == len(single["host_cpu"]) == 2  # just before and just after the pool
    for layout in (single, pool):
        assert layout["env_steps_per_s_median"] > 0 and layout["updates_per_s_median"] > 0
        for shares in layout["host_cpu"]:
            assert shares["busy"] > 0 and abs(sum(shares.values()) - 1) < 0.01
    baseline = sum(single["env_steps_per_s"]) / 2
    assert pool["baseline_env_steps_per_s"] == [round(baseline, 1)] and "env_speedup_vs_1" not in single
    assert pool["env_speedup_vs_1"] == [round(pool["env_steps_per_s"][0] / baseline, 2)]
    assert pool["env_speedup_vs_1_median"] == pool["env_speedup_vs_1"][0] == pool["env_speedup_vs_1_range"][0]
    assert pool["cpu_ms_per_frame"]["workers"] > 0 and pool["peak_rss_mb"]["largest_worker"] > 0
    assert single["peak_rss_mb"]["largest_worker"] is None


@pytest.mark.parametrize("backend", ["pybullet", "batched"])
def test_in_process_collector_acts_with_the_learners_own_module(perception, backend):
    """No weights are pushed to the in-process collector (only Ray's get them): it must act with
    the very module the learner updates."""
    from torchrl_explore.control.collection import make_collector
    from torchrl_explore.control.network import make_actor, make_exploration_policy
    from torchrl_explore.control.train_env import TrainEnv

    config = preset("paper", **TINY)
    actor = make_actor(config.hidden)
    policy, _ = make_exploration_policy(actor, config)
    scale = Scale(backend=backend, envs=2 if backend == "batched" else 1)
    make_env = TrainEnv("straight_corridor", perception, config.env, backend=backend, envs=scale.envs)
    collector = make_collector(make_env, policy, scale, env=make_env(), seed=0, init_random_frames=0, device="cpu")
    try:
        acting = {p.data_ptr() for p in collector.policy.parameters()}
        assert acting and acting == {p.data_ptr() for p in actor.parameters()}
    finally:
        collector.shutdown()
