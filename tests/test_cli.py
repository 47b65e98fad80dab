"""The ``torchrl-explore`` command line: each command's fast path, and its errors."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_explore.cli import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_worlds_list(capsys):
    assert main(["worlds", "list"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in ("straight_corridor", "circular_corridor", "complex_world"))


def test_worlds_show_png(tmp_path, capsys, write_world):
    from conftest import box_room

    for world in ("complex_world", str(write_world(box_room()))):
        png = tmp_path / "map.png"
        assert main(["worlds", "show", world, "--png", str(png)]) == 0
        assert png.read_bytes()[:8] == PNG_MAGIC
    assert "route" in capsys.readouterr().out


def test_bad_world_is_one_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"name": "x", "walls": [], "start_poses": [[0, 0, 0]], "route": [[0, 0], [1, 0]]}))
    assert main(["worlds", "show", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.json" in err and "'walls'" in err and "Traceback" not in err


def test_worlds_generate_writes_a_file_that_loads_back_as_the_seeds_world(tmp_path):
    import numpy as np

    from torchrl_explore.worlds import load_world
    from torchrl_explore.worlds.generate import random_world

    out = tmp_path / "w.json"
    assert main(["worlds", "generate", "--seed", "3", "--out", str(out)]) == 0
    assert load_world(out).to_dict() == random_world(np.random.default_rng(3), name="random_3").to_dict()


def test_worlds_generate_open_end_writes_the_seeds_ring_cut_into_an_open_route(tmp_path):
    import numpy as np

    from torchrl_explore.worlds import load_world
    from torchrl_explore.worlds.generate import random_world

    out = tmp_path / "w.json"
    assert main(["worlds", "generate", "--seed", "3", "--open-end", "--out", str(out)]) == 0
    world = load_world(out)
    assert not world.loop
    assert world.to_dict() == random_world(np.random.default_rng(3), name="random_3", open_end=True).to_dict()
    assert main(["worlds", "generate", "--seed", "3", "--corner-obstacle", "--out", str(out)]) == 0
    assert load_world(out).to_dict() == random_world(np.random.default_rng(3), name="random_3",
                                                     corner_obstacle=True).to_dict()
    assert main(["worlds", "generate", "--seed", "3", "--obstacle-run", "--out", str(out)]) == 0
    assert load_world(out).to_dict() == random_world(np.random.default_rng(3), name="random_3",
                                                     obstacle_run=True).to_dict()
    assert main(["worlds", "generate", "--seed", "3", "--tight-bends", "--out", str(out)]) == 0
    tight = load_world(out)
    assert tight.name == "tight_3"  # not random_3: a report of both rings of one seed tells them apart
    assert tight.to_dict() == random_world(np.random.default_rng(3), name="tight_3", tight=True).to_dict()


def test_worlds_pool_writes_the_worlds_a_run_trains_on(tmp_path, capsys):
    from torchrl_explore.batched import BatchedCorridorEnv
    from torchrl_explore.worlds import load_world

    assert main(["worlds", "pool", "--seed", "3", "--count", "2", "--out", str(tmp_path)]) == 0
    files = sorted(tmp_path.glob("*.json"))
    assert [f.name for f in files] == ["pool3_random-0.json", "pool3_random-1.json"]
    trained_on = BatchedCorridorEnv("random", num_envs=1, seed=3, random_pool=4).worlds[:2]
    assert [load_world(f).to_dict()["walls"] for f in files] == [w.to_dict()["walls"] for w in trained_on]
    assert main(["worlds", "pool", "--seed", "3", "--count", "6", "--open-routes", "0.5", "--out", str(tmp_path / "o")]) == 0
    opened = BatchedCorridorEnv("random", num_envs=1, seed=3, random_pool=6, open_routes=0.5).worlds
    assert [load_world(f).to_dict() == w.to_dict() for f, w in zip(sorted((tmp_path / "o").glob("*.json")), opened)] == [True] * 6
    assert 0 < sum(not w.loop for w in opened) < 6
    assert main(["worlds", "pool", "--seed", "3", "--count", "3", "--corner-obstacles", "1", "--out", str(tmp_path / "c")]) == 0
    near = BatchedCorridorEnv("random", num_envs=1, seed=3, random_pool=3, corner_obstacles=1.0).worlds
    assert [load_world(f).to_dict() for f in sorted((tmp_path / "c").glob("*.json"))] == [w.to_dict() for w in near]
    assert main(["worlds", "pool", "--seed", "3", "--count", "4", "--obstacle-runs", "1", "--out", str(tmp_path / "s")]) == 0
    runs = BatchedCorridorEnv("random", num_envs=1, seed=3, random_pool=4, obstacle_runs=1.0).worlds
    assert [load_world(f).to_dict() for f in sorted((tmp_path / "s").glob("*.json"))] == [w.to_dict() for w in runs]
    plain = BatchedCorridorEnv("random", num_envs=1, seed=3, random_pool=4).worlds
    assert sum(len(w.obstacles) for w in runs) > sum(len(w.obstacles) for w in plain)
    assert main(["worlds", "pool", "--seed", "3", "--count", "2", "--tight-bends", "1", "--out", str(tmp_path / "t")]) == 0
    bent = BatchedCorridorEnv("random", num_envs=1, seed=3, random_pool=2, tight_bends=1.0).worlds
    assert [load_world(f).to_dict() for f in sorted((tmp_path / "t").glob("*.json"))] == [w.to_dict() for w in bent]
    assert all("tight" in w.description for w in bent)
    assert main(["worlds", "pool", "--count", "0", "--out", str(tmp_path / "none")]) == 2
    assert "--count must be >= 1" in capsys.readouterr().err and not (tmp_path / "none").exists()


def test_demo_writes_pictures_and_summary(tmp_path):
    assert main(["demo", "--world", "straight_corridor", "--steps", "40", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    # forward to the dead end (about 30 steps) crashes once, then a second episode starts
    assert summary["episodes"][0]["cause"] == "min_depth" and len(summary["episodes"]) == 2
    for name in ("trajectory.png", "depth.png"):
        assert (tmp_path / name).read_bytes()[:8] == PNG_MAGIC


def test_console_script_is_installed():
    exe = shutil.which("torchrl-explore", path=str(Path(sys.executable).parent))
    assert exe is not None
    result = subprocess.run([exe, "worlds", "list"], capture_output=True, text=True)
    assert result.returncode == 0 and "complex_world" in result.stdout


def test_unknown_option_is_rejected(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--wrold", "x"])
    assert exc.value.code == 2 and "--wrold" in capsys.readouterr().err


def test_bench_runs_a_benchmark_script(capsys):
    assert main(["bench", "env", "--steps", "20", "--world", "straight_corridor"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["benchmark"] == "env" and report["steps"] == 20 and report["env_steps_per_s"] > 0
    assert main(["bench", "nothing"]) == 2


def test_bench_from_an_installed_package_says_it_needs_the_checkout(capsys, monkeypatch, tmp_path):
    import torchrl_explore.cli as cli

    monkeypatch.setattr(cli, "BENCHMARKS", tmp_path / "site-packages" / "benchmarks")  # as in a wheel's install
    assert main(["bench", "env"]) == 2
    assert "the benchmarks are scripts of the project's checkout" in capsys.readouterr().err


POLICY = "straight_corridor"  # a shipped policy, by name


@pytest.mark.parametrize("option", [["--episodes", "0"], ["--max-steps", "0"]])
def test_evaluate_without_episodes_or_steps_is_one_clear_error(capsys, option):
    assert main(["evaluate", "--policy", POLICY, *option]) == 2
    err = capsys.readouterr().err
    assert err.startswith("torchrl-explore: error: evaluate needs at least 1 episode of at least 1 step")
    assert err.count("\n") == 1

class _Opaque:
    """Not a type that weights-only loading allows."""


def test_a_policy_file_holding_a_pickle_is_refused_without_torchs_weights_only_hint(tmp_path, capsys):
    pickled = tmp_path / "pickled.pt"
    torch.save({"format": "torchrl_explore.policy", "obj": _Opaque()}, pickled)
    assert main(["evaluate", "--policy", str(pickled), "--world", "straight_corridor"]) == 2
    err = capsys.readouterr().err
    assert "pickled.pt is not a readable policy file: it holds a pickled test_cli._Opaque" in err
    assert "weights_only" not in err and err.count("\n") == 1


def test_evaluate_on_the_batched_backend(tmp_path, capsys):
    report_path = tmp_path / "eval.json"
    assert main(["evaluate", "--policy", "circular_corridor", "--backend", "batched", "--episodes", "3",
                 "--max-steps", "20", "--json", str(report_path)]) == 0
    report = json.loads(report_path.read_text())
    assert report["backend"] == "batched" and report["world"] == "circular_corridor" and report["loop"]
    assert len(report["episodes"]) == 3 and all(1 <= e["steps"] <= 20 for e in report["episodes"])
    assert all(e["cause"] == "time_limit" for e in report["episodes"])  # the shipped policy drives 20 steps
    assert main(["evaluate", "--policy", "circular_corridor", "--backend", "batched", "--episodes", "2",
                 "--max-steps", "5", "--depth-noise", "kinect", "--json", str(report_path)]) == 0
    assert json.loads(report_path.read_text())["depth_noise"] == "kinect"
    captured = capsys.readouterr()
    assert "(kinect noise)" in captured.out  # the table names the row
    assert "evaluate circular_corridor" in captured.err  # and a progress bar ran over the steps


def test_worlds_mirror_writes_the_left_right_mirror_image(tmp_path):
    from torchrl_explore.worlds import load_world, mirror_world

    out = tmp_path / "m.json"
    assert main(["worlds", "mirror", "complex_world", "--out", str(out)]) == 0
    mirrored = load_world(out)
    assert mirrored.to_dict() == mirror_world(load_world("complex_world")).to_dict()
    assert mirrored.name == "complex_world_mirrored"
