"""Kill anywhere: a run killed at any point of its checkpoint writes resumes to the same result as
a run that was never interrupted, and leaves nothing behind (control/checkpointer.py)."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import torch
from conftest import assert_same_run, train

from torchrl_explore import fileio
from torchrl_explore.control.collection import Scale
from torchrl_explore.control.config import preset
from torchrl_explore.control.recipe import recipe_argv
from torchrl_explore.perception.checkpoint import save_checkpoint
from torchrl_explore.perception.model import PerceptionNet

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "circular_corridor.py"
TINY = dict(iterations=40, hidden=(16, 8, 8), buffer_size=64, batch_size=8, learning_starts=8, q_every=10,
            test_every=20, test_episodes=1, test_max_steps=6, checkpoint_every=10, eval_states=4, eps_steps=40)
WRAPPED = {**TINY, "buffer_size": 16}  # the ring buffer wraps twice before the last checkpoint
POINTS_PER_CHECKPOINT = 7  # delta (written, renamed), state.pt (written, renamed), latest (same), pruned


@pytest.fixture(scope="module")
def perception(tmp_path_factory):
    torch.manual_seed(0)
    return str(save_checkpoint(tmp_path_factory.mktemp("perc") / "perception.pt", PerceptionNet()))


def _reference(tmp_path_factory, perception, config) -> Path:
    run = tmp_path_factory.mktemp("reference") / "run"
    before = fileio.crash_points_passed()
    train(preset("paper", **config), "circular_corridor", run, seed=3, perception=perception)
    assert fileio.crash_points_passed() - before == 4 * POINTS_PER_CHECKPOINT  # 4 checkpoints
    return run


@pytest.fixture(scope="module")
def reference(tmp_path_factory, perception):
    return _reference(tmp_path_factory, perception, TINY)


@pytest.fixture(scope="module")
def wrapped_reference(tmp_path_factory, perception):
    return _reference(tmp_path_factory, perception, WRAPPED)


def _killed_run(run: Path, perception: str, config: dict, kill_at: int, preset_name: str = "paper",
                world: str = "circular_corridor", scale: Scale | None = None, device: str | None = None) -> None:
    """The recipe as a user runs it, SIGKILLed at its ``kill_at``-th crash point."""
    argv = recipe_argv(preset(preset_name, **config), world, run, seed=3, perception=perception, scale=scale,
                       device=device)
    cmd = [sys.executable, str(RECIPE), *argv]
    env = dict(os.environ, **{fileio.KILL_AT_WRITE: str(kill_at)})
    result = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == -9, f"not killed at crash point {kill_at}: {result.stderr[-1500:]}"


def _nothing_left_behind(run: Path) -> None:
    """Only the last two checkpoints, only the deltas they name, no temporary files."""
    checkpoints = sorted(p.name for p in (run / "checkpoints").glob("it_*"))
    assert checkpoints == ["it_000030", "it_000040"]
    needed = set()
    for name in checkpoints:
        needed |= set(torch.load(run / "checkpoints" / name / "state.pt", weights_only=True)["replay"]["deltas"])
    assert {p.name for p in (run / "replay").iterdir()} == needed
    assert not [p for p in run.rglob(".*") if p.is_file()], "temporary files left behind"


def _kill_resume_compare(tmp_path, perception, reference, config, kill_at):
    run = tmp_path / f"killed_at_{kill_at}"
    _killed_run(run, perception, config, kill_at)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        train(None, None, run, resume=True)
    assert_same_run(run, reference)
    _nothing_left_behind(run)


# The second checkpoint's crash points: 1 its delta's temporary file written, 2 the delta renamed,
# 3 and 4 the same for state.pt, 5 and 6 for latest, 7 pruned. The default run kills after each
# write and after the pruning; the slow test kills at every point of the run.
@pytest.mark.parametrize("point", [2, 4, 6, 7])
def test_killed_at_each_write_of_a_checkpoint_resumes_to_the_same_run(tmp_path, perception, reference, point):
    _kill_resume_compare(tmp_path, perception, reference, TINY, POINTS_PER_CHECKPOINT + point)


@pytest.mark.slow
@pytest.mark.parametrize("kill_at", range(1, 4 * POINTS_PER_CHECKPOINT + 1))
def test_killed_at_every_crash_point_of_a_run_resumes_to_the_same_run(tmp_path, perception, reference, kill_at):
    _kill_resume_compare(tmp_path, perception, reference, TINY, kill_at)


@pytest.mark.parametrize("point", [2])
def test_killed_after_the_buffer_wrapped_resumes_to_the_same_run(tmp_path, perception, wrapped_reference, point):
    _kill_resume_compare(tmp_path, perception, wrapped_reference, WRAPPED, 3 * POINTS_PER_CHECKPOINT + point)


MEMORY = {**TINY, "last_action": True, "history": (2, 4), "n_steps": 3}  # what the policy remembers, and the window


CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")


@pytest.mark.parametrize("layout", ["pybullet", "batched", pytest.param("batched-cuda", marks=CUDA)])
def test_a_killed_run_with_memory_resumes_to_the_same_run(tmp_path, perception, layout):
    """The running episodes go on where they were: the simulator's (every robot's on the batched
    backend, with its generator), the last command and the frames behind the history, and the
    n-step window's last frames, whose transitions the killed run had not stored yet."""
    scale = Scale(backend="batched", envs=4, updates_per_batch=2, random_pool=3) if "batched" in layout else None
    device = "cuda" if layout.endswith("cuda") else None
    config, world = (({**MEMORY, "expert_margin": 1.0}, "random") if scale else (MEMORY, "circular_corridor"))
    reference = tmp_path / "reference"
    train(preset("tuned", **config), world, reference, seed=3, perception=perception, scale=scale, device=device)
    run = tmp_path / "killed"
    _killed_run(run, perception, config, POINTS_PER_CHECKPOINT + 6, preset_name="tuned", world=world, scale=scale,
                device=device)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        train(None, None, run, resume=True, device=device)  # the device is not part of the run's layout
    assert_same_run(run, reference)


def test_a_checkpoint_of_an_earlier_version_resumes_its_pybullet_episode(tmp_path, perception, reference):
    """Before the memory transforms, a checkpoint held the pybullet episode alone (under "env"):
    such a run folder still resumes bit for bit."""
    run = tmp_path / "earlier"
    _killed_run(run, perception, TINY, POINTS_PER_CHECKPOINT + 7)  # right after the 2nd checkpoint
    path = run / "checkpoints" / "it_000020" / "state.pt"
    payload = torch.load(path, weights_only=True)
    payload["env"] = payload.pop("episodes")["simulator"]
    torch.save(payload, path)
    train(None, None, run, resume=True)
    assert_same_run(run, reference)


def test_an_orphan_delta_does_not_break_a_second_resume(tmp_path, perception, reference):
    """Killed in its final checkpoint (iteration 35) after the delta is written, before latest
    names it; resumed to a new total (40), then resumed once more: that second resume once found
    the orphan delta counted in the buffer and refused for good."""
    run = tmp_path / "twice"
    _killed_run(run, perception, {**TINY, "iterations": 35}, 3 * POINTS_PER_CHECKPOINT + 2)
    assert "delta_0000030_0000035.pt" in {p.name for p in (run / "replay").iterdir()}  # the orphan
    train(None, None, run, resume=True, iterations=40)
    assert train(None, None, run, resume=True).iterations == 40
    assert_same_run(run, reference)
    _nothing_left_behind(run)


def test_an_unreadable_latest_checkpoint_falls_back_to_the_previous_one(tmp_path, perception, reference):
    """A power loss can leave a renamed file empty if the disk lied about the sync: the previous
    generation is kept until the next one is durable, and the resume takes it, with a warning."""
    run = tmp_path / "power_loss"
    _killed_run(run, perception, TINY, 2 * POINTS_PER_CHECKPOINT + 7)  # right after the 3rd checkpoint
    latest = (run / "checkpoints" / "latest").read_text()
    assert latest == "it_000030" and (run / "checkpoints" / "it_000020").is_dir()
    (run / "checkpoints" / latest / "state.pt").write_bytes(b"")
    with pytest.warns(UserWarning, match=r"resuming from it_000020: .*it_000030/state.pt cannot be read"):
        train(None, None, run, resume=True)
    assert_same_run(run, reference)
    _nothing_left_behind(run)


def test_checkpoint_files_are_synced_before_they_are_named(tmp_path, perception, monkeypatch):
    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        return real_fsync(fd)

    def replace(src, dst):
        events.append(("replace", str(src), str(dst)))
        return real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    run = tmp_path / "run"
    train(preset("paper", **{**TINY, "iterations": 10}), "circular_corridor", run, seed=3, perception=perception)
    renames = [(i, e) for i, e in enumerate(events) if e[0] == "replace"]
    targets = {Path(e[2]).name for _, e in renames}
    assert {"state.pt", "latest", "delta_0000000_0000010.pt"} <= targets
    for i, (_, src, dst) in renames:
        synced = [e[1] for e in events[:i] if e[0] == "fsync"]
        assert src in synced, f"{dst} renamed before its data was synced"
        assert str(Path(dst).parent) in [e[1] for e in events[i:] if e[0] == "fsync"], f"{dst}'s folder not synced"
