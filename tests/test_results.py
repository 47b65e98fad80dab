"""The results table: grouping by seed suffix, statistics over seeds, own-world evaluation."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from torchrl_explore.cli import main as cli_main
from torchrl_explore.control import run_folder
from torchrl_explore.control.config import preset
from torchrl_explore.control.network import make_actor
from torchrl_explore.control.results import (file_labels, goal_interval, markdown_table, own_world, policy_group,
                                             summarise)
from torchrl_explore.control.shipped import SHIPPED_POLICIES, policy_path, shipped_policy_names
from torchrl_explore.perception.checkpoint import save_checkpoint
from torchrl_explore.perception.model import PerceptionNet


def _episode(score, steps, cause="time_limit", laps=0, fraction=0.5, progress=1.0, loop=True):
    return {"score": score, "steps": steps, "cause": cause, "distance": 1.0, "laps": laps, "route_fraction": fraction,
            "progress": progress, "loop": loop}


def test_policy_group_drops_the_seed_suffix():
    assert policy_group("data/policies/seeds/circular_corridor-tuned-s2.pt") == "circular_corridor-tuned"
    assert policy_group("runs/complex_world-tuned-seed1/policy.pt") == "complex_world-tuned"
    assert policy_group("runs/complex_world-tuned-seed1/policy_best.pt") == "complex_world-tuned (best)"
    assert policy_group("data/policies/complex_world.pt") == "complex_world"


def test_summary_is_mean_and_std_over_seeds_of_each_seeds_mean():
    reports = [
        {"group": "g", "world": "ring", "loop": True, "max_steps": 10,
         "episodes": [_episode(10, 10), _episode(0, 4, "min_depth")]},           # seed mean score 5
        {"group": "g", "world": "ring", "loop": True, "max_steps": 10,
         "episodes": [_episode(15, 10, laps=1), _episode(15, 10, laps=1)]},       # seed mean score 15
        {"group": "g", "world": "ring", "loop": True, "max_steps": 10,             # survived, but circled
         "episodes": [_episode(10, 10, progress=0.2), _episode(10, 10, progress=-0.4)]},
        {"group": "h", "world": "dead_end", "loop": False, "max_steps": 10,
         "episodes": [_episode(-20, 30, "min_depth", fraction=0.95, loop=False),
                      _episode(-45, 5, "min_depth", fraction=0.1, loop=False)]},
    ]
    rows = {(r["group"], r["world"]): r for r in summarise(reports)}
    ring = rows["g", "ring"]
    assert ring["seeds"] == 3
    assert ring["score"] == pytest.approx((10.0, (50 / 3) ** 0.5))
    assert ring["steps"] == pytest.approx((9.0, 2 ** 0.5))
    assert ring["laps"] == pytest.approx((1 / 3, (2 / 9) ** 0.5))
    assert ring["goal"] == (3, 6) and ring["goal_name"] == "survived" and ring["circling"] == 2
    dead_end = rows["h", "dead_end"]
    assert dead_end["goal"] == (1, 2) and dead_end["goal_name"] == "reached end"
    table = markdown_table(summarise(reports))
    assert ("| g | ring | 3 | 10 ± 4 | 9 ± 1 | 0.3 ± 0.5 | 3/6 survived 10 steps, no circling (95%: 19%-81%) | 2 "
            "| 2 circling, 1 min_depth |") in table
    assert ("| h | dead_end | 1 | -32 ± 0 | 18 ± 0 | 0.0 ± 0.0 | 1/2 reached end (95%: 9%-91%) | 0 "
            "| 1 min_depth |") in table


def test_goal_interval_is_wilsons():
    z2 = 1.96 ** 2
    assert goal_interval(0, 5) == pytest.approx((0.0, z2 / (5 + z2)))  # none met: the closed form at 0
    assert goal_interval(5, 5) == pytest.approx((5 / (5 + z2), 1.0))
    assert goal_interval(3, 5) == pytest.approx((0.2307, 0.8824), abs=1e-4)  # Wilson's tables
    assert goal_interval(20, 45) == pytest.approx((0.3094, 0.5882), abs=1e-4)
    low, high = goal_interval(3, 50)
    assert low < 3 / 50 < high and high - low < goal_interval(3, 5)[1] - goal_interval(3, 5)[0]
    with pytest.raises(ValueError, match="at least one episode"):
        goal_interval(0, 0)


@pytest.fixture(scope="module")
def seed_policies(tmp_path_factory):
    """Two untrained policies of one group (the table's plumbing does not need trained ones)."""
    folder = tmp_path_factory.mktemp("policies")
    torch.manual_seed(0)
    perception = save_checkpoint(folder / "perception.pt", PerceptionNet())
    paths = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        paths.append(run_folder.save_policy(folder, make_actor((8, 8, 8)), preset("tuned"), perception,
                                            "straight_corridor", half=True, path=folder / f"straight-tuned-s{seed}.pt"))
    return paths


def test_evaluate_command_writes_the_table_for_the_policies_own_world(seed_policies, tmp_path, capsys):
    assert own_world(seed_policies[0]) == "straight_corridor"
    out = tmp_path / "table.md"
    assert cli_main(["evaluate", "--policy", *map(str, seed_policies), "--episodes", "2", "--max-steps", "4",
                     "--markdown", str(out), "--plot", str(tmp_path / "pictures")]) == 0
    lines = out.read_text().splitlines()
    assert len(lines) == 3 and lines[2].startswith("| straight-tuned | straight_corridor | 2 |")
    assert "0/4 reached end (95%: 0%-49%)" in lines[2]  # 4 steps cannot reach the end
    assert capsys.readouterr().out.count("0/2 met the goal (95%: 0%-66%)") == 2  # each policy's line
    for seed in (0, 1):
        assert (tmp_path / "pictures" / f"straight-tuned-s{seed}-straight_corridor.png").read_bytes()[:4] == b"\x89PNG"


def test_evaluate_with_kinect_noise_names_it_in_the_report_and_the_table(seed_policies, tmp_path, capsys):
    report, table = tmp_path / "eval.json", tmp_path / "table.md"
    assert cli_main(["evaluate", "--policy", str(seed_policies[0]), "--episodes", "1", "--max-steps", "3",
                     "--depth-noise", "kinect", "--json", str(report), "--markdown", str(table)]) == 0
    assert json.loads(report.read_text())["depth_noise"] == "kinect"
    assert table.read_text().splitlines()[2].startswith("| straight-tuned | straight_corridor (kinect noise) | 1 |")
    with pytest.raises(SystemExit):
        cli_main(["evaluate", "--policy", str(seed_policies[0]), "--depth-noise", "gaussian"])
    assert "invalid choice: 'gaussian'" in capsys.readouterr().err


def test_a_policy_trained_on_a_world_file_needs_the_world_named(tmp_path, seed_policies, write_world):
    from conftest import box_room

    payload = torch.load(seed_policies[0], weights_only=True)
    payload["world"] = "my_room"
    odd = tmp_path / "odd.pt"
    torch.save(payload, odd)
    with pytest.raises(run_folder.RunFolderError, match="not a built-in world: name the world"):
        own_world(odd)
    assert cli_main(["evaluate", "--policy", str(odd), "--world", str(write_world(box_room(size=5.0))),
                     "--episodes", "1", "--max-steps", "2"]) == 0


def test_export_policy_halves_the_weights_and_keeps_the_actions(seed_policies, tmp_path):
    from torchrl_explore.control.evaluation import GreedyPolicy

    src = tmp_path / "full.pt"
    payload = torch.load(seed_policies[0], weights_only=True)
    payload["control"] = {k: v.float() for k, v in payload["control"].items()}
    torch.save(payload, src)
    dst = tmp_path / "shipped" / "straight.pt"
    assert cli_main(["export-policy", str(src), str(dst)]) == 0
    shipped = torch.load(dst, weights_only=True)
    assert all(v.dtype == torch.float16 for v in shipped["control"].values())
    saved = sum(v.numel() * 2 for v in shipped["control"].values())  # bytes the halving saves
    assert dst.stat().st_size < src.stat().st_size - 0.9 * saved
    full, half = (GreedyPolicy(*run_folder.load_policy(p)[:2]) for p in (src, dst))
    frames = np.random.default_rng(0).uniform(0.5, 4.0, size=(20, 120, 160)).astype(np.float32)
    assert [full(f) for f in frames] == [half(f) for f in frames]
    assert cli_main(["export-policy", str(tmp_path / "missing.pt"), str(tmp_path / "x.pt")]) == 2
    assert not (tmp_path / "x.pt").exists()


def test_export_policy_of_several_files_is_one_ensemble_of_their_networks(seed_policies, tmp_path):
    """``export-policy A B OUT`` writes one policy whose Q-values are the mean of A's and B's, an
    ensemble in it gives each of its networks, and members that differ or an ensemble as a run's
    start are refused by name, writing nothing."""
    from conftest import last_action_policy

    from torchrl_explore.control.network import actor_input

    pair, triple = tmp_path / "pair.pt", tmp_path / "triple.pt"
    assert cli_main(["export-policy", *map(str, seed_policies), str(pair)]) == 0
    assert cli_main(["export-policy", str(pair), str(seed_policies[0]), str(triple)]) == 0
    assert [len(torch.load(p, weights_only=True)["control"]) for p in (pair, triple)] == [2, 3]
    features = torch.rand(16, 64, 15, 20)

    def q_values(path):
        actor = run_folder.load_policy(path)[1]
        return actor(actor_input(actor, features))["action_value"]

    q0, q1 = q_values(seed_policies[0]), q_values(seed_policies[1])
    assert not torch.allclose(q0, q1)
    torch.testing.assert_close(q_values(pair), (q0 + q1) / 2)
    torch.testing.assert_close(q_values(triple), (2 * q0 + q1) / 3)

    # The members' memory inputs reach every network: two copies of a policy that chooses by its
    # last command drive as it does.
    last = last_action_policy(tmp_path)
    twice = tmp_path / "twice.pt"
    assert cli_main(["export-policy", str(last), str(last), str(twice)]) == 0
    from torchrl_explore.control.evaluation import GreedyPolicy

    one, two = (GreedyPolicy(*run_folder.load_policy(p)[:2]) for p in (last, twice))
    frames = np.random.default_rng(1).uniform(0.5, 4.0, size=(6, 120, 160)).astype(np.float32)
    assert [one(f) for f in frames] == [two(f) for f in frames] == [0, 1, 2, 0, 1, 2]

    wrong = tmp_path / "mixed.pt"
    assert cli_main(["export-policy", str(seed_policies[0]), str(last), str(wrong)]) == 2
    assert not wrong.exists()
    with pytest.raises(run_folder.RunFolderError, match="ensemble of 2 networks"):
        run_folder.read_init_policy(pair, preset("tuned").replace(hidden=(8, 8, 8)), None)


SHIPPED = sorted(SHIPPED_POLICIES.rglob("*.pt"))
RESULTS = sorted((Path(__file__).parents[1] / "data" / "policies").rglob("*.pt"))
"""Measured policies kept in the repository, not the package (README, The explorer: the first explorer, open
routes in the pool)."""


@pytest.mark.parametrize("path", SHIPPED + RESULTS, ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_shipped_policies_load_fit_the_size_limit_and_drive(path):
    """Each shipped policy file loads, is at most 20 MB, names the world it was trained on, and
    drives its world's first 60 steps in the pybullet env without a crash, through its shield if it
    carries one (its full evaluation:
    README, Results) — also those trained only on the batched backend (``batched/<world>-batched.pt``).
    The explorer, trained on random worlds, drives one it never saw: ``data/worlds/hexagon_ring.json``."""
    from torchrl_explore.control.evaluation import GreedyPolicy, run_episode
    from torchrl_explore.envs import CorridorEnv

    assert path.stat().st_size <= 20e6
    perception, actor, meta = run_folder.load_policy(path)
    world = policy_group(path).removesuffix("-batched")
    if world == "explorer" or path.parent.name.startswith("explorer"):
        assert meta["world"] == "random"
        world = Path(__file__).parents[1] / "data" / "worlds" / "hexagon_ring.json"
    else:
        assert meta["world"] == world
    env = CorridorEnv(world, start="fixed", max_episode_steps=60)
    episode = run_episode(env, GreedyPolicy(perception, actor, meta["shield"]), max_steps=60, seed=0)
    env.close()
    if world == "straight_corridor":  # a dead end: driving it means reaching the end wall
        assert episode.route_fraction >= 0.9, episode
    else:
        assert episode.cause == "time_limit", episode


def test_shipped_policies_are_found_by_name_and_a_wrong_name_lists_them(tmp_path, capsys):
    assert len(SHIPPED) == 15 and shipped_policy_names()[:6] == [
        "circular_corridor", "circular_corridor-batched", "circular_corridor-s1", "circular_corridor-s2", "complex_world",
        "complex_world-batched"]
    assert policy_path("explorer-s1") == SHIPPED_POLICIES / "seeds" / "explorer-s1.pt"
    assert policy_path("complex_world-s2") == SHIPPED_POLICIES / "seeds" / "complex_world-s2.pt"
    assert policy_path("circular_corridor") == SHIPPED_POLICIES / "circular_corridor.pt"
    assert policy_path("circular_corridor-batched") == SHIPPED_POLICIES / "batched" / "circular_corridor-batched.pt"
    assert policy_path(SHIPPED[0]) == SHIPPED[0]
    out = tmp_path / "eval.json"
    assert cli_main(["evaluate", "--policy", "straight_corridor", "--episodes", "1", "--max-steps", "3",
                     "--start", "fixed", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["world"] == "straight_corridor" and Path(report["policy"]) == SHIPPED_POLICIES / "straight_corridor.pt"
    capsys.readouterr()
    assert cli_main(["evaluate", "--policy", "circular_coridor"]) == 2
    err = capsys.readouterr().err
    assert "circular_coridor does not exist, and it is not the name of a shipped policy (circular_corridor," in err
    assert cli_main(["evaluate", "--policy", "runs/circular_corridor"]) == 2  # a path is never taken for a name


def test_a_policys_subnormal_control_weights_load_as_zero(tmp_path):
    """As perception checkpoints: a subnormal weight would make every Q-value slow to compute."""
    torch.manual_seed(0)
    actor = make_actor((8, 8, 8))
    net = actor.module[0].module
    with torch.no_grad():
        net.mlp[0].weight[0, :5] = 1e-42
    perception = save_checkpoint(tmp_path / "perception.pt", PerceptionNet())
    path = run_folder.save_policy(tmp_path, actor, preset("tuned"), perception, "straight_corridor")
    loaded = run_folder.load_policy(path)[1].module[0].module
    assert torch.all(loaded.mlp[0].weight[0, :5] == 0)
    assert torch.equal(loaded.mlp[0].weight[1:], net.mlp[0].weight[1:])


@pytest.mark.parametrize("backend", ["pybullet", "batched"])
def test_evaluate_trace_writes_every_step_with_q_values_and_the_experts_command(tmp_path, backend):
    import csv

    from torchrl_explore.control.evaluation import TRACE_COLUMNS, trained_labels
    from torchrl_explore.teleop import Expert
    from torchrl_explore.worlds import load_world

    report_path = tmp_path / "eval.json"
    assert cli_main(["evaluate", "--policy", "explorer", "--world", "circular_corridor", "--episodes", "2",
                     "--max-steps", "12", "--backend", backend, "--trace", str(tmp_path / "trace"),
                     "--json", str(report_path), "--no-shield"]) == 0  # the network's own commands
    report = json.loads(report_path.read_text())
    with open(report["trace"], newline="") as f:
        rows = list(csv.reader(f))
    assert Path(report["trace"]) == tmp_path / "trace" / "explorer-circular_corridor.csv"
    assert rows[0] == ["episode", *TRACE_COLUMNS] and "traces" not in report
    expert = Expert(load_world("circular_corridor"), trained_labels(run_folder.read_policy_payload("explorer")["dqn"]))
    for episode, summary in enumerate(report["episodes"]):
        mine = [dict(zip(rows[0], map(float, r))) for r in rows[1:] if int(r[0]) == episode]
        assert [int(r["step"]) for r in mine] == list(range(summary["steps"]))  # one row per step, in order
        for r in mine:
            q = [r["q_left"], r["q_forward"], r["q_right"]]
            assert int(r["command"]) == q.index(max(q))  # the greedy command of the Q-values written beside it
            pose = (r["x"], r["y"], r["yaw"])  # rounded to 4 decimals: the command may flip at the dead band's edge
            assert int(r["expert"]) == expert.act(pose) or abs(abs(expert.heading_error(pose)) - 0.2) < 1e-3
    moved = [(float(a[2]), float(a[3])) != (float(b[2]), float(b[3])) for a, b in zip(rows[1:], rows[2:])]
    assert sum(moved) >= len(moved) - 1  # each row is the pose of its own step


@pytest.mark.parametrize("backend", ["pybullet", "batched"])
def test_trace_expert_follows_the_rule_of_the_policys_training_labels(tmp_path, backend):
    """A policy's trace is beside the expert of its own training labels: the wide expert for one
    trained with ``expert_wide_corners``, the centre line's for one without."""
    from torchrl_explore.batched.evaluation import run_batched_episodes
    from torchrl_explore.control.evaluation import evaluate_policy, trained_labels
    from torchrl_explore.teleop import Expert, ExpertConfig
    from torchrl_explore.worlds import load_world

    world = load_world("circular_corridor")
    payload = torch.load(policy_path("explorer"), weights_only=True)
    assert trained_labels({}) == ExpertConfig()  # a file from before the option: the centre line
    for wide_corners in (1.0, 0.0):
        payload["dqn"] = {**payload["dqn"], "expert_wide_corners": wide_corners}
        assert trained_labels(payload["dqn"]) == ExpertConfig(wide_corners=wide_corners)
        torch.save(payload, tmp_path / "policy.pt")
        report = evaluate_policy(tmp_path / "policy.pt", "circular_corridor", episodes=2, max_steps=40, start="route",
                                 progress=False, trace=True,
                                 run_episodes=run_batched_episodes if backend == "batched" else None)
        own = Expert(world, ExpertConfig(wide_corners=wide_corners))
        other = Expert(world, ExpertConfig(wide_corners=1.0 - wide_corners))
        rows = [row for trace in report["traces"] for row in trace]
        near_band = [abs(abs(own.heading_error(r[1:4])) - own.config.dead_band) < 1e-3 for r in rows]
        assert all(r[-1] == own.act(r[1:4]) or edge for r, edge in zip(rows, near_band))
        assert sum(r[-1] != other.act(r[1:4]) for r in rows) >= 3  # the two rules differ here: the check can fail


def test_policies_of_one_file_name_get_files_of_their_own(tmp_path):
    assert file_labels(["runs/x/circular-s0.pt", "runs/y/complex-s0.pt"]) == {
        "runs/x/circular-s0.pt": "circular-s0", "runs/y/complex-s0.pt": "complex-s0"}  # today's names
    for run in ("a", "b/c"):
        (tmp_path / run).mkdir(parents=True)
        shutil.copy(policy_path("explorer"), tmp_path / run / "policy.pt")
    assert cli_main(["evaluate", "--policy", str(tmp_path / "a" / "policy.pt"), str(tmp_path / "b/c/policy.pt"),
                     "--world", "circular_corridor", "--episodes", "1", "--max-steps", "3", "--backend", "batched",
                     "--trace", str(tmp_path / "trace")]) == 0
    assert sorted(p.name for p in (tmp_path / "trace").iterdir()) == [
        "a-policy-circular_corridor.csv", "b-c-policy-circular_corridor.csv"]
