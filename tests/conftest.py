"""Shared fixtures: small worlds written to tmp files."""

from __future__ import annotations

import json

import pytest


@pytest.fixture
def write_world(tmp_path):
    """Write a world dict to a JSON file and return its path."""

    def _write(data, name="world.json"):
        path = tmp_path / name
        path.write_text(json.dumps(data))
        return path

    return _write


def box_room(size=4.0, wall_x=None, name="room"):
    """A square room centred on the origin; ``wall_x`` adds a wall across it at that x (face = wall_x - 0.05)."""
    h = size / 2
    corners = [(-h, -h), (h, -h), (h, h), (-h, h)]
    walls = [{"from": list(corners[i]), "to": list(corners[(i + 1) % 4])} for i in range(4)]
    if wall_x is not None:
        walls.append({"from": [wall_x, -h], "to": [wall_x, h]})
    return {"name": name, "walls": walls, "start_poses": [[0.0, 0.0, 0.0]], "route": [[0, 0], [1, 0]]}



def train(config, world, out, **kwargs):
    """Train as a user does, through a recipe's command line, in this process (see run_recipe)."""
    from torchrl_explore.control.recipe import run_recipe

    return run_recipe(config, world, out, **kwargs)


def assert_same_run(run, reference) -> None:
    """``run`` logged the same metrics (wall-clock times aside) and ended with the same control
    weights, bit for bit, as ``reference``."""
    import torch

    from torchrl_explore.control import run_folder

    a, b = run_folder.read_metrics(reference), run_folder.read_metrics(run)
    assert a.keys() == b.keys()
    for key in a:
        if not key.startswith("time/"):  # wall-clock seconds differ between any two runs
            assert a[key] == b[key], key
    pa = torch.load(reference / "policy.pt", weights_only=True)["control"]
    pb = torch.load(run / "policy.pt", weights_only=True)["control"]
    assert all(torch.equal(pa[k], pb[k]) for k in pa)
