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
import torch

from torchrl_explore.control import run_folder
from torchrl_explore.control.collection import Scale, WorkerError
from torchrl_explore.control.config import preset
from torchrl_explore.control.recipe import main as recipe_main
from torchrl_explore.control.trainer import train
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
    train(preset("paper", **TINY), "straight_corridor", run, seed=1, perception=perception, progress=False)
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
    result = train(preset("paper", **TINY), "straight_corridor", run, seed=1, perception=perception,
                   progress=False, scale=Scale(workers=2))
    assert result.iterations == 40
    _same_run_shape(run, single_run)
    assert len(run_folder.read_metrics(run)["train/loss"][0]) == 40 - 8 + 1  # as many gradient steps as frames
    # a resume with workers starts new episodes and goes on logging where the checkpoint stopped
    assert train(None, None, run, resume=True, iterations=50, progress=False, scale=Scale(workers=2)).iterations == 50
    assert run_folder.read_metrics(run)["train/loss"][0][-11:] == list(range(40, 51))


def _kill_a_worker_at(iteration: int):
    def kill(it):
        if it == iteration:
            workers = mp.active_children()  # ParallelEnv's simulator processes
            assert len(workers) == 2
            os.kill(workers[0].pid, signal.SIGKILL)
    return kill


def test_a_dead_worker_stops_the_run_with_its_checkpoint_intact(tmp_path, perception):
    run = tmp_path / "run"
    # the worker is named with its pid, or (when the collector has already closed it) by TorchRL's own error
    with pytest.raises(WorkerError, match=r"worker \d.*(killed by signal 9|exit code -9).*stopped at iteration "
                                          r"2[67], its last checkpoint \(it_000020\) is intact: resume with --resume"):
        train(preset("paper", **TINY), "straight_corridor", run, seed=1, perception=perception, progress=False,
              scale=Scale(workers=2), on_iteration=_kill_a_worker_at(25))
    assert not (run / "policy.pt").exists()  # nothing written after the failure
    assert train(None, None, run, resume=True, progress=False, scale=Scale(workers=2)).iterations == 40
    assert len(run_folder.read_metrics(run)["train/loss"][0]) == 40 - 8 + 1


def test_bad_scale_options_get_one_line_errors(tmp_path, capsys, monkeypatch):
    for argv in (["--workers", "0"], ["--workers", "-2"]):
        with pytest.raises(SystemExit) as exit_:
            recipe_main("straight_corridor", "paper", "", [*argv, "--out", str(tmp_path / "x")])
        assert exit_.value.code == 2
        assert "--workers must be a whole number >= 1" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ray", None)  # as if ray were not installed
    with pytest.raises(SystemExit):
        recipe_main("straight_corridor", "paper", "", ["--ray", "--out", str(tmp_path / "x")])
    assert "install it with pip install 'torchrl_explore[ray]'" in capsys.readouterr().err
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
    result = recipe_main("straight_corridor", "paper", "", [*settings, "--seed", "1", "--perception", perception,
                                                            "--workers", "2", "--ray", "--no-plots", "--out", str(run)])
    assert result.iterations == 40
    _same_run_shape(run, single_run)
