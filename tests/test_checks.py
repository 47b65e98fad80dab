"""JSON's true is an int to Python: every whole-number and number check refuses it (checks.py)."""

from __future__ import annotations

import pytest

from torchrl_explore.batched import BatchedCorridorEnv
from torchrl_explore.checks import is_number, is_whole
from torchrl_explore.control.collection import Scale
from torchrl_explore.transforms import check_history_steps, check_pool_kernel
from torchrl_explore.worlds.world import WorldError, parse_world


def test_whole_numbers_and_numbers_are_not_bools():
    assert is_whole(3) and not is_whole(True) and not is_whole(3.0) and not is_whole("3")
    assert is_number(3) and is_number(0.5) and not is_number(False) and not is_number("0.5")


def test_each_check_refuses_true_for_a_count():
    with pytest.raises(ValueError, match="whole numbers >= 1"):
        check_history_steps([True, 8])
    with pytest.raises(ValueError, match="two whole numbers"):
        check_pool_kernel([True, 2], (15, 20))
    with pytest.raises(ValueError, match="--envs must be a whole number >= 1, got True"):
        Scale(backend="batched", envs=True)
    with pytest.raises(ValueError, match="--hard-worlds is a share of episodes"):
        Scale(backend="batched", hard_worlds=True)
    with pytest.raises(ValueError, match="num_envs must be an integer >= 1, got True"):
        BatchedCorridorEnv("straight_corridor", num_envs=True)
    world = {"name": "w", "walls": [{"from": [0, 0], "to": [True, 0]}], "start_poses": [[0, 0, 0]],
             "route": [[0, 0], [1, 0]]}
    with pytest.raises(WorldError, match="must be a number, got True"):
        parse_world(world)
