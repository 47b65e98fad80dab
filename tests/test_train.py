"""The DQN pipeline end to end on a tiny budget: run folder, evaluate, plot, kill and resume."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal

import pytest
from conftest import assert_same_run, train
import torch

from torchrl_explore.cli import main as cli_main
from torchrl_explore.control import run_folder
from torchrl_explore.control.checkpointer import load_tests
from torchrl_explore.control.config import preset
from torchrl_explore.control.recipe import load_recipe
from torchrl_explore.perception.checkpoint import save_checkpoint
from torchrl_explore.perception.model import PerceptionNet

TINY = dict(iterations=40, hidden=(16, 8, 8), buffer_size=64, batch_size=8, learning_starts=8, q_every=10,
            test_every=20, test_episodes=2, test_max_steps=8, checkpoint_every=10, eval_states=4, eps_steps=40)


@pytest.fixture(scope="module")
def perception(tmp_path_factory):
    """An untrained CNN: the pipeline's plumbing does not depend on what the features mean."""
    torch.manual_seed(0)
    return str(save_checkpoint(tmp_path_factory.mktemp("perc") / "perception.pt", PerceptionNet()))


def test_run_writes_the_run_folder_and_evaluate_reads_its_policy(tmp_path, perception, write_world):
    from conftest import box_room

    run = tmp_path / "run"
    result = train(preset("paper", **TINY), "straight_corridor", run, seed=1, perception=perception)
    assert result.iterations == 40
    config = json.loads((run / "config.json").read_text())
    assert config["dqn"]["gamma"] == 0.85 and config["world"] == "straight_corridor" and "torchrl" in config["versions"]
    metrics = run_folder.read_metrics(run)
    assert len(metrics["train/loss"][0]) == 40 - 8 + 1  # a gradient step every iteration once learning starts
    assert metrics["eval/q_forward"][0] == [10, 20, 30, 40]
    assert metrics["eval/test_score"][0] == [20, 40]
    assert (run / "checkpoints" / "latest").read_text() == "it_000040"
    assert (run / "policy_best.pt").exists()
    assert load_tests(run)[-1]["episodes"][0]["trajectory"]

    assert cli_main(["plot", str(run)]) == 0
    for png in ("loss.png", "q_values.png", "test_scores.png", "trajectories.png"):
        assert (run / png).read_bytes()[:4] == b"\x89PNG"
    assert cli_main(["plot", str(run), str(run)]) == 2  # several runs need --out
    assert cli_main(["plot", str(run), str(run), "--out", str(tmp_path / "seeds")]) == 0
    for png in ("seeds_loss.png", "seeds_q_values.png", "seeds_test_scores.png"):
        assert (tmp_path / "seeds" / png).read_bytes()[:4] == b"\x89PNG"

    report_path = tmp_path / "eval.json"
    world_file = write_world(box_room(size=5.0))
    assert cli_main(["evaluate", "--policy", str(run / "policy.pt"), "--world", str(world_file),
                     "--episodes", "2", "--max-steps", "5", "--json", str(report_path)]) == 0
    report = json.loads(report_path.read_text())
    assert report["world"] == "room" and len(report["episodes"]) == 2
    assert set(report["episodes"][0]) == {"score", "steps", "cause", "distance", "laps", "route_fraction",
                                           "progress", "loop", "overridden", "outcome"}
    assert report["shield"] is None and report["episodes"][0]["overridden"] == 0  # a run's policy has none
    assert report["mean_steps"] == sum(e["steps"] for e in report["episodes"]) / 2
    assert all(e["cause"] == "time_limit" or e["steps"] <= 5 for e in report["episodes"])

    with pytest.raises(run_folder.RunFolderError, match="already holds a run"):
        train(preset("paper", **TINY), "straight_corridor", run, perception=perception)


def test_bad_policy_files_get_clear_errors(tmp_path):
    bad = tmp_path / "policy.pt"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(run_folder.RunFolderError, match="not a readable policy file"):
        run_folder.load_policy(bad)
    torch.save({"weights": torch.zeros(2)}, bad)
    with pytest.raises(run_folder.RunFolderError, match="not a torchrl_explore policy"):
        run_folder.load_policy(bad)


def test_a_run_started_from_a_policy_starts_from_its_weights(tmp_path, perception):
    """--init-policy: with a learning rate of 0 the run ends with the policy's weights, not the
    fresh ones its seed would give; a policy of another network or CNN, or a resume, is refused
    before any run folder is written."""
    source = tmp_path / "source"
    train(preset("paper", **TINY), "straight_corridor", source, seed=1, perception=perception)
    still = preset("paper", **TINY).replace(lr=0.0)
    started, fresh = tmp_path / "started", tmp_path / "fresh"
    train(still, "straight_corridor", started, seed=2, perception=perception, init_policy=source / "policy.pt")
    train(still, "straight_corridor", fresh, seed=2, perception=perception)

    def control(run):
        return torch.load(run / "policy.pt", weights_only=True)["control"]

    assert all(torch.equal(control(started)[k], v) for k, v in control(source).items())
    assert not all(torch.equal(control(fresh)[k], v) for k, v in control(source).items())
    assert json.loads((started / "config.json").read_text())["init_policy"] == str(source / "policy.pt")
    assert json.loads((fresh / "config.json").read_text())["init_policy"] is None

    with pytest.raises(run_folder.RunFolderError, match=r"control network differs.*hidden \(16, 8, 8\) \(the run's: "
                                                        r"\(16, 16, 8\)\)"):
        train(still.replace(hidden=(16, 16, 8)), "straight_corridor", tmp_path / "wider", perception=perception,
              init_policy=source / "policy.pt")
    torch.manual_seed(1)
    other = save_checkpoint(tmp_path / "other.pt", PerceptionNet())
    with pytest.raises(run_folder.RunFolderError, match="other perception weights"):
        train(still, "straight_corridor", tmp_path / "other_cnn", perception=other, init_policy=source / "policy.pt")
    with pytest.raises(ValueError, match="--init-policy starts a new run"):
        load_recipe("straight_corridor").main(["--resume", str(started), "--init-policy", str(source / "policy.pt")])
    assert not (tmp_path / "wider").exists() and not (tmp_path / "other_cnn").exists()


def _train_and_die(run, perception, die_at):
    def die(it):
        if it == die_at:
            os.kill(os.getpid(), signal.SIGKILL)

    train(preset("paper", **TINY), "circular_corridor", run, seed=3, perception=perception,
          on_iteration=die)


def test_killed_run_resumes_to_the_same_metrics(tmp_path, perception):
    whole = tmp_path / "whole"
    train(preset("paper", **TINY), "circular_corridor", whole, seed=3, perception=perception)

    killed = tmp_path / "killed"
    proc = mp.get_context("spawn").Process(target=_train_and_die, args=(killed, perception, 27))
    proc.start()
    proc.join(timeout=300)
    assert proc.exitcode == -signal.SIGKILL
    assert (killed / "checkpoints" / "latest").read_text() == "it_000020"  # killed between checkpoints
    assert max(run_folder.read_metrics(killed)["train/loss"][0]) == 20  # metrics are written at each checkpoint

    train(None, None, killed, resume=True)
    assert_same_run(killed, whole)
    losses = run_folder.read_metrics(killed)["train/loss"]
    # resuming a finished run trains no further
    assert train(None, None, killed, resume=True).iterations == 40
    assert run_folder.read_metrics(killed)["train/loss"] == losses


def test_prioritized_replay_runs_through_the_same_loop(tmp_path, perception):
    from torchrl.data import PrioritizedSampler

    from torchrl_explore.control.prioritized import make_prioritized_sampler

    assert isinstance(make_prioritized_sampler(10), PrioritizedSampler)  # the buffer's priority path applies
    run = tmp_path / "prio"
    train(preset("paper", **TINY, prioritized=True), "straight_corridor", run, perception=perception)
    assert len(run_folder.read_metrics(run)["train/loss"][0]) == 40 - 8 + 1


def test_unavailable_logger_fails_before_writing(tmp_path, perception):
    try:
        import torch.utils.tensorboard  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("tensorboard is installed here")
    with pytest.raises(ValueError, match="logger 'tensorboard' is not available"):
        train(preset("paper", **TINY), "straight_corridor", tmp_path / "tb", perception=perception,
              logger="tensorboard")
    assert not (tmp_path / "tb").exists()


def test_finetune_perception_trains_the_cnn_and_ships_it_in_the_policy(tmp_path, perception):
    from torchrl_explore.perception.checkpoint import load_checkpoint

    run = tmp_path / "ft"
    config = preset("tuned", **{**TINY, "finetune_perception": True, "lr": 1e-3})
    train(config, "straight_corridor", run, perception=perception)
    assert run_folder.read_config(run)["dqn"]["finetune_perception"] is True
    assert len(run_folder.read_metrics(run)["train/loss"][0]) == 40 - 8 + 1
    start = load_checkpoint(perception).state_dict()
    frozen_policy, tuned_policy = (run_folder.load_policy(p) for p in (_frozen_policy(tmp_path, perception), run / "policy.pt"))
    tuned = tuned_policy[0][1].model.state_dict()  # the PerceptionTransform's CNN
    assert any(not torch.equal(start[k], tuned[k]) for k in start if k.startswith("trunk")), "the CNN did not train"
    assert all(torch.equal(start[k], v) for k, v in frozen_policy[0][1].model.state_dict().items())
    # the fine-tuned policy reads depth like any other: through the evaluate command
    assert cli_main(["evaluate", "--policy", str(run / "policy.pt"), "--world", "straight_corridor",
                     "--episodes", "1", "--max-steps", "3"]) == 0


def _frozen_policy(tmp_path, perception):
    run = tmp_path / "frozen"
    train(preset("tuned", **{**TINY, "iterations": 10}), "straight_corridor", run, perception=perception)
    return run / "policy.pt"


def test_export_policy_from_a_checkpoint_gives_that_checkpoints_weights(tmp_path, perception):
    """``export-policy RUN/checkpoints/it_N`` writes the weights the run had at frame N: at the last
    checkpoint, the run's own policy.pt (half precision); a folder that is not a checkpoint is one error.
    With ``keep_policies`` the run writes the same file for every checkpoint, the pruned ones too."""
    run = tmp_path / "run"
    train(preset("paper", **TINY, keep_policies=True), "straight_corridor", run, seed=2, perception=perception)
    kept = sorted(p.name for p in (run / "policies").iterdir())
    assert kept == ["it_000010.pt", "it_000020.pt", "it_000030.pt", "it_000040.pt"]
    earlier_checkpoint, last = sorted((run / "checkpoints").glob("it_*"))  # frames 30 and 40: the run keeps two
    dst = tmp_path / "mid.pt"
    assert cli_main(["export-policy", str(last), str(dst)]) == 0
    exported = torch.load(dst, weights_only=True)
    final = torch.load(run / "policy.pt", weights_only=True)
    assert exported["world"] == final["world"] == "straight_corridor" and exported["hidden"] == [16, 8, 8]
    assert all(torch.equal(exported["control"][k], final["control"][k].half()) for k in final["control"])
    earlier = tmp_path / "earlier.pt"
    assert cli_main(["export-policy", str(earlier_checkpoint), str(earlier)]) == 0
    assert any(not torch.equal(torch.load(earlier, weights_only=True)["control"][k], exported["control"][k])
               for k in final["control"])
    for name, file in ((earlier_checkpoint.name, earlier), (last.name, dst)):
        kept_weights = torch.load(run / "policies" / f"{name}.pt", weights_only=True)["control"]
        assert all(torch.equal(kept_weights[k], v) for k, v in torch.load(file, weights_only=True)["control"].items())
    assert cli_main(["export-policy", str(tmp_path), str(tmp_path / "x.pt")]) == 2
    assert not (tmp_path / "x.pt").exists()
