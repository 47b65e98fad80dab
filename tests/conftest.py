"""Shared fixtures and helpers: small worlds written to tmp files, training runs, a policy that reads its last
command, the batched evaluation checked against robots driven one by one."""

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


def last_action_policy(folder):
    """A policy file (``folder/last.pt``) whose network chooses by its last command, whatever the
    frame: after left forward, after forward right, after right left, from rest left; so that a
    test can tell whether it was given the right one."""
    import torch

    from torchrl_explore.control import run_folder
    from torchrl_explore.control.config import preset
    from torchrl_explore.control.network import control_net, make_actor

    torch.manual_seed(0)
    actor = make_actor((8, 8, 8), last_action=True)
    mlp = control_net(actor).mlp
    with torch.no_grad():
        for layer in (mlp[2], mlp[4], mlp[6]):
            layer.weight.zero_(), layer.bias.zero_()
        mlp[2].weight[:, :8] = 0.01 * torch.randn(8, 8)  # the features: a little
        for last, following in enumerate((1, 2, 0, 0)):
            mlp[2].weight[last, 8 + last] = mlp[4].weight[last, last] = 1.0
            mlp[6].weight[following, last] = 1.0
    return run_folder.save_policy(folder, actor, preset("tuned").replace(last_action=True), None,
                                  "circular_corridor", path=folder / "last.pt")


def assert_batched_episodes_drive_as_one_robot_each(perception, actor, max_steps: int, seed: int = 2):
    """The batched backend's greedy episodes (circular corridor, 3 robots) follow, step by step,
    the poses of the same robots each driven by a ``GreedyPolicy`` of its own, frame by frame: so
    the batched evaluation hands every robot the memory (last command, earlier frames) it would
    have alone."""
    import torch

    from torchrl_explore.batched import BatchedCorridorEnv
    from torchrl_explore.batched.evaluation import run_batched_episodes
    from torchrl_explore.control.evaluation import GreedyPolicy

    episodes = run_batched_episodes(GreedyPolicy(perception, actor), "circular_corridor", episodes=3,
                                    max_steps=max_steps, seed=seed)
    batched = BatchedCorridorEnv("circular_corridor", num_envs=3, seed=seed, start="jitter", max_episode_steps=max_steps)
    td, drivers = batched.reset(), [GreedyPolicy(perception, actor) for _ in range(3)]
    for step in range(max(e.steps for e in episodes)):
        td["action"] = torch.tensor([d(f.numpy()) for d, f in zip(drivers, td["depth"])])
        td = batched.step(td)["next"]
        for i, e in enumerate(episodes):
            if step < e.steps:
                assert e.trajectory[step + 1] == pytest.approx(tuple(td["info", "pose"][i, :2].tolist()))
    assert max(e.steps for e in episodes) > 5
