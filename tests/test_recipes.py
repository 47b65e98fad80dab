"""Every recipe runs end to end on a tiny budget, as a user runs it (a subprocess)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_explore.control import run_folder
from torchrl_explore.control.config import preset
from torchrl_explore.control.recipe import parse_overrides
from torchrl_explore.envs import EnvConfig
from torchrl_explore.perception.checkpoint import SHIPPED_SYMMETRIC_PERCEPTION, save_checkpoint
from torchrl_explore.perception.model import PerceptionNet

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
TINY = ["--iterations", "12", "--set", "hidden=[16,8,8]", "--set", "buffer_size=32", "--set", "batch_size=4",
        "--set", "learning_starts=4", "--set", "q_every=6", "--set", "test_every=12", "--set", "test_episodes=1",
        "--set", "test_max_steps=5", "--set", "checkpoint_every=6", "--set", "eval_states=2"]


@pytest.fixture(scope="module")
def perception(tmp_path_factory):
    torch.manual_seed(0)
    return str(save_checkpoint(tmp_path_factory.mktemp("perc") / "perception.pt", PerceptionNet()))


def _run(*args):
    return subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("recipe", ["straight_corridor", "circular_corridor", "complex_world"])
def test_recipe_smoke(recipe, tmp_path, perception):
    out = tmp_path / "run"
    result = _run(RECIPES / f"{recipe}.py", *TINY, "--perception", perception, "--out", out)
    assert result.returncode == 0, result.stderr[-2000:]
    assert f"trained {recipe}: 12 iterations" in result.stdout
    for name in ("config.json", "policy.pt", "loss.png", "q_values.png", "test_scores.png", "trajectories.png"):
        assert (out / name).exists(), name
    resumed = _run(RECIPES / f"{recipe}.py", "--resume", out, "--iterations", "18", "--no-plots")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"trained {recipe}: 18 iterations" in resumed.stdout


def test_explorer_recipe_trains_on_the_batched_random_pool(tmp_path):
    """The explorer's own defaults (batched backend, 64 robots, the explorer preset on the shipped
    symmetric CNN) hold unless an option says otherwise."""
    out = tmp_path / "run"
    result = _run(RECIPES / "explorer.py", *TINY, "--random-pool", "3", "--hard-worlds", "0.5", "--out", out,
                  "--no-plots", "--set", "history=[2,4]")
    assert result.returncode == 0, result.stderr[-2000:]
    assert "trained random: 12 iterations" in result.stdout
    layout = json.loads((out / "config.json").read_text())["layout"]
    assert (layout["backend"], layout["envs"], layout["updates_per_batch"], layout["random_pool"],
            layout["hard_worlds"]) == ("batched", 64, 4, 3, 0.5)
    saved = json.loads((out / "config.json").read_text())
    assert saved["dqn"]["batch_size"] == 4  # --set over the explorer preset
    overridden = {"iterations", "history"} | {pair.partition("=")[0] for pair in TINY[3::2]}  # TINY's --set keys
    expected = json.loads(json.dumps(preset("explorer").to_dict()))
    assert {k: v for k, v in saved["dqn"].items() if k not in overridden} == \
        {k: v for k, v in expected.items() if k not in overridden}
    assert saved["perception"] == str(SHIPPED_SYMMETRIC_PERCEPTION)
    resumed = _run(RECIPES / "explorer.py", "--resume", out, "--iterations", "18", "--random-pool", "3", "--no-plots")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "trained random: 18 iterations" in resumed.stdout
    _, actor, meta = run_folder.load_policy(out / "policy.pt")  # the memory the recipe trained with
    assert actor.in_keys == ["features", "last_action", "history"] and tuple(meta["dqn"]["history"]) == (2, 4)


def test_recipe_rejects_unknown_options(tmp_path):
    result = _run(RECIPES / "straight_corridor.py", "--iteratoins", "5")
    assert result.returncode == 2 and "unrecognized arguments: --iteratoins" in result.stderr
    result = _run(RECIPES / "straight_corridor.py", "--set", "learning_rate=1", "--out", tmp_path / "x")
    assert result.returncode == 2 and "unknown DQN option 'learning_rate'" in result.stderr
    result = _run(RECIPES / "straight_corridor.py", "--set", 'env={"bogus": 1}', "--out", tmp_path / "x")
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if not line.startswith("pybullet build time")]  # pybullet's
    assert lines == [
        "straight_corridor.py: error: DQNConfig.env: unknown env option(s) ['bogus']; known: "
        + str(sorted(f.name for f in dataclasses.fields(EnvConfig)))]
    result = _run(RECIPES / "straight_corridor.py", "--set", 'env={"start": "nowhere"}', "--out", tmp_path / "x")
    assert result.returncode == 2 and "EnvConfig.start must be one of" in result.stderr
    assert not (tmp_path / "x").exists()  # nothing written for a bad command line
    result = _run(RECIPES / "straight_corridor.py", "--set", "expert_margin=1.0", "--out", tmp_path / "x")
    assert result.returncode == 2 and "expert_margin needs --backend batched" in result.stderr
    assert not (tmp_path / "x").exists()
    for memory in ("last_action=true", "history=[8]"):
        result = _run(RECIPES / "straight_corridor.py", "--set", memory, "--workers", "2", "--out", tmp_path / "x")
        assert result.returncode == 2 and "last_action and history need the policy's memory where the env steps" in result.stderr
        assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("pair, message", [
    ("keep_policies=yes", "DQNConfig.keep_policies must be true or false, got 'yes'"),
    ("lr=fast", "DQNConfig.lr must be a number, got 'fast'"),
    ("iterations=1.5", "DQNConfig.iterations must be a whole number, got 1.5"),
    ("double_dqn=1", "DQNConfig.double_dqn must be true or false, got 1"),
    ("hidden=[64,64.5,32]", r"DQNConfig.hidden must be a list of whole numbers, got \(64, 64.5, 32\)"),
    ("optimizer=3", "DQNConfig.optimizer must be a string, got 3"),
])
def test_a_set_value_of_the_wrong_kind_is_refused_naming_the_option(pair, message):
    with pytest.raises(ValueError, match=message):
        preset("explorer", **parse_overrides([pair]))


def test_a_bad_env_option_is_refused_by_the_config_itself():
    with pytest.raises(ValueError, match=r"unknown env option\(s\) \['bogus'\]"):
        preset("tuned", env={"bogus": 1})
