"""Training on the batched backend: the same recipes and run folder, a batch per collector step."""

from __future__ import annotations

import json

import pytest
import torch
from conftest import train
from tensordict import TensorDict

from torchrl_explore.control import run_folder
from torchrl_explore.control.collection import Scale
from torchrl_explore.control.config import preset
from torchrl_explore.control.network import actor_input
from torchrl_explore.control.recipe import load_recipe
from torchrl_explore.perception.checkpoint import save_checkpoint
from torchrl_explore.perception.model import PerceptionNet

TINY = dict(iterations=48, hidden=(16, 8, 8), buffer_size=64, batch_size=8, learning_starts=8, q_every=10,
            test_every=20, test_episodes=1, test_max_steps=6, checkpoint_every=16, eval_states=4, eps_steps=40)
BATCHED = Scale(backend="batched", envs=8, updates_per_batch=3)


@pytest.fixture(scope="module")
def perception(tmp_path_factory):
    torch.manual_seed(0)
    return str(save_checkpoint(tmp_path_factory.mktemp("perc") / "perception.pt", PerceptionNet()))


def test_a_batched_run_trains_k_steps_per_batch_and_resumes(tmp_path, perception):
    run = tmp_path / "run"
    result = train(preset("tuned", **TINY), "circular_corridor", run, seed=2, perception=perception, scale=BATCHED)
    assert result.iterations == 48  # frames: 6 batches of 8 robots
    metrics = run_folder.read_metrics(run)
    assert metrics["train/epsilon"][0] == [8, 16, 24, 32, 40, 48]
    assert metrics["train/loss"][0] == [8, 16, 24, 32, 40, 48]  # learning starts at 8 frames, one row per batch
    assert result.timings["update"] > 0 and metrics["eval/q_forward"][0] == [16, 24, 32, 40]  # each 10 passed
    assert metrics["eval/test_score"][0] == [24, 40, 48]  # 20 passed at 24, 40 at 40, and the last
    assert (run / "checkpoints" / "latest").read_text() == "it_000048"
    layout = json.loads((run / "config.json").read_text())["layout"]
    assert (layout["backend"], layout["envs"], layout["updates_per_batch"]) == ("batched", 8, 3)
    # one resume to a total that is not a multiple of the batch: it stops at exactly that frame; the
    # layout (batched, 8 robots) comes from config.json, as none is given
    assert train(None, None, run, resume=True, iterations=60).iterations == 60
    assert run_folder.read_metrics(run)["train/epsilon"][0][-2:] == [56, 60]
    # resumed with another number of robots: the saved episodes do not fit, new ones start
    more = Scale(backend="batched", envs=6, updates_per_batch=3)
    with pytest.warns(UserWarning, match="saved episodes are of 8 robots .* this env has 6 .* start new episodes"):
        assert train(None, None, run, resume=True, iterations=72, scale=more).iterations == 72
    assert run_folder.read_metrics(run)["train/epsilon"][0][-2:] == [66, 72]


def test_batched_options_are_checked_before_any_run_folder(tmp_path):
    recipe = load_recipe("circular_corridor")
    out = ["--out", str(tmp_path / "x")]
    for pybullet_cannot in (["--envs", "4"], ["--random-pool", "500"], ["--hard-worlds", "0.5"]):
        with pytest.raises(ValueError, match="--envs, --updates-per-batch, --random-pool and --hard-worlds go with "
                                             "--backend batched"):
            recipe.main([*pybullet_cannot, *out])
    with pytest.raises(ValueError, match="use --envs N, not --workers or --ray"):
        recipe.main(["--backend", "batched", "--workers", "2", *out])
    with pytest.raises(ValueError, match="--envs must be a whole number >= 1"):
        recipe.main(["--backend", "batched", "--envs", "0", *out])
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="--device cuda: not available here"):
            recipe.main(["--backend", "batched", "--device", "cuda", *out])
    assert not (tmp_path / "x").exists()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_a_batched_run_on_cuda(tmp_path, perception):
    run = tmp_path / "cuda"
    argv = ["--backend", "batched", "--envs", "64", "--updates-per-batch", "2", "--device", "cuda", "--iterations",
            "640", "--perception", perception, "--out", str(run), "--no-plots", "--no-progress",
            "--set", "learning_starts=64", "--set", "test_every=640", "--set", "test_max_steps=10"]
    assert load_recipe("circular_corridor").main(argv).iterations == 640
    assert torch.load(run / "policy.pt", weights_only=True)["control"]


def test_the_expert_margin_trains_on_the_batched_experts_labels(tmp_path, perception):
    """``expert_margin``: the env labels its frames, the replay keeps the labels, the loss reads
    them and the run logs how often the robots' commands agreed with the expert's."""
    run = tmp_path / "run"
    result = train(preset("tuned", **TINY, expert_margin=1.0), "random", run, seed=0, perception=perception,
                   scale=Scale(backend="batched", envs=8, random_pool=3))
    assert result.iterations == 48
    agreement = run_folder.read_metrics(run)["train/expert_agreement"]
    assert agreement[0] == [8, 16, 24, 32, 40, 48] and all(0.0 <= v <= 1.0 for v in agreement[1])
    assert 0.0 < sum(agreement[1]) < len(agreement[1])  # random actions agree now and then, not always
    # the labels are in the replay checkpoint: a resume trains on them again
    assert train(None, None, run, resume=True, iterations=64).iterations == 64
    assert run_folder.read_metrics(run)["train/expert_agreement"][0][-2:] == [56, 64]


def test_a_run_with_the_last_command_as_input_trains_stores_it_and_writes_a_policy_that_reads_it(tmp_path, perception):
    run = tmp_path / "run"
    config = preset("tuned", **TINY).replace(last_action=True)
    train(config, "circular_corridor", run, seed=2, perception=perception, scale=BATCHED)
    _, actor, meta = run_folder.load_policy(run / "policy.pt")
    assert actor.in_keys == ["features", "last_action"] and meta["dqn"]["last_action"]
    replay = run / "replay"
    stored = torch.load(sorted(replay.glob("delta_*.pt"))[0], weights_only=True)
    # A transition holds the command taken before it and, in its next state, the command itself.
    assert torch.equal(stored["next"]["last_action"], stored["action"])
    assert {0, 1, 2, 3} >= set(stored["last_action"].tolist()) and 3 in stored["last_action"].tolist()


def test_a_symmetric_n_step_run_stores_n_step_transitions_and_writes_a_symmetric_policy(tmp_path):
    from torchrl_explore.perception import symmetrize_kernels_

    torch.manual_seed(0)
    perception = save_checkpoint(tmp_path / "symmetric.pt", symmetrize_kernels_(PerceptionNet()))
    run = tmp_path / "run"
    config = preset("tuned", **TINY).replace(n_steps=3, mirror_symmetric=True, last_action=True)
    assert train(config, "circular_corridor", run, seed=2, perception=perception, scale=BATCHED).iterations == 48
    stored = torch.load(sorted((run / "replay").glob("delta_*.pt"))[0], weights_only=True)
    steps = stored["steps_to_next_obs"].flatten()
    assert set(steps.tolist()) <= {1, 2, 3} and 3 in steps.tolist()
    # a window shorter than 3 steps ended its episode there
    assert stored["next"]["done"].flatten()[steps < 3].all()
    transform, actor, meta = run_folder.load_policy(run / "policy.pt")
    assert meta["dqn"]["n_steps"] == 3 and run_folder.read_policy_payload(run / "policy.pt")["mirror_symmetric"]
    # the policy's Q-values of a mirrored frame are its Q-values of the frame, left and right swapped
    depth = 0.5 + 4 * torch.rand(2, 120, 160)
    q, q_mirror = (actor(actor_input(actor, transform(TensorDict({"depth": d}, [2]))["features"], last))["action_value"]
                   for d, last in ((depth, torch.tensor([0, 3])), (depth.flip(-1), torch.tensor([2, 3]))))
    assert torch.allclose(q, q_mirror[:, [2, 1, 0]], atol=1e-5)


def test_n_step_returns_are_refused_where_frames_arrive_out_of_order(tmp_path):
    with pytest.raises(ValueError, match="n_steps > 1 needs each robot's frames in order"):
        load_recipe("circular_corridor").main(["--out", str(tmp_path / "x"), "--workers", "2", "--set", "n_steps=3"])
    with pytest.raises(ValueError, match="n_steps must be a whole number >= 1"):
        load_recipe("circular_corridor").main(["--out", str(tmp_path / "x"), "--set", "n_steps=0"])
    assert not (tmp_path / "x").exists()
