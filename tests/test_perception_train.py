"""Supervised training of the perception CNN: split, augmentation, learning, outputs."""

import pytest
import torch

from torchrl_explore.perception import (
    PerceptionConfig,
    TrainConfig,
    load_checkpoint,
    plot_training,
    read_checkpoint,
    save_checkpoint,
    split_by_episode,
    train_perception,
)
from torchrl_explore.perception.train import augment, evaluate

# A small network keeps the learning test at a few seconds on 2 cores; the architecture itself
# is tested in test_perception_model.py.
SMALL = PerceptionConfig(channels=(8, 8, 16))


def corridor_frames(n_episodes=24, per_episode=10, seed=0):
    """Synthetic corridor views whose label follows from the depth: a wall much nearer on the
    left -> turn right (2), nearer on the right -> turn left (0), else forward (1)."""
    g = torch.Generator().manual_seed(seed)
    columns = torch.arange(160)
    floor = torch.linspace(2.0, 0.8, 30)[:, None]
    frames, labels, episodes = [], [], []
    for episode in range(n_episodes):
        for _ in range(per_episode):
            left, right = (0.6 + 3.5 * torch.rand(2, generator=g)).tolist()
            frame = torch.where(columns < 80, left, right).expand(120, 160).clone()
            frame[90:] = torch.minimum(frame[90:], floor)
            frames.append(frame)
            labels.append(2 if left < 0.75 * right else 0 if right < 0.75 * left else 1)
            episodes.append(episode)
    return torch.stack(frames), torch.tensor(labels), torch.tensor(episodes)


def test_split_by_episode_has_no_leakage_and_covers_everything():
    episodes = torch.arange(50).repeat_interleave(7)[torch.randperm(350)]
    train, val = split_by_episode(episodes, val_fraction=0.2, seed=3)
    train_ids, val_ids = set(episodes[train].tolist()), set(episodes[val].tolist())
    assert not train_ids & val_ids
    assert len(val_ids) == 10 and len(train_ids) == 40
    assert sorted(torch.cat([train, val]).tolist()) == list(range(350))
    again, _ = split_by_episode(episodes, val_fraction=0.2, seed=3)
    assert torch.equal(train, again)
    other, _ = split_by_episode(episodes, val_fraction=0.2, seed=4)
    assert not torch.equal(train, other)


def test_split_keeps_one_episode_each_side_and_refuses_one_episode():
    train, val = split_by_episode(torch.tensor([0, 0, 1, 1]), val_fraction=0.9, seed=0)
    assert len(train) == 2 and len(val) == 2
    with pytest.raises(ValueError, match=r"at least 2 episodes.*\[5\]"):
        split_by_episode(torch.tensor([5, 5, 5]), 0.2, 0)


def test_augment_flip_mirrors_frame_and_swaps_turn_labels():
    depth = torch.rand(6, 120, 160) + 1
    labels = torch.tensor([0, 1, 2, 0, 1, 2])
    config = TrainConfig(noise_scale=0.0, missing_max=0.0, flip_prob=1.0)
    out, out_labels = augment(depth, labels, config, torch.Generator().manual_seed(0))
    assert torch.equal(out, depth.flip(-1))
    assert out_labels.tolist() == [2, 1, 0, 2, 1, 0]


def test_augment_noise_and_missing_pixels_look_like_a_sensor():
    depth = torch.full((4, 120, 160), 3.0)
    depth[:, 0, 0] = float("nan")  # a hole stays a hole
    config = TrainConfig(noise_scale=1.0, missing_max=0.2, flip_prob=0.0)
    out, _ = augment(depth, torch.ones(4, dtype=torch.long), config, torch.Generator().manual_seed(0))
    assert depth[:, 1:].eq(3.0).all()  # input untouched
    assert out[:, 0, 0].isnan().all()
    holes = out == 0
    assert 0 < holes.float().mean() < 0.2
    readings = out[(out > 0) & ~out.isnan()]
    # Kinect sigma at 3 m is 0.0012 + 0.0019 * 2.6**2 = 0.014 m
    assert readings.std().item() == pytest.approx(0.014, rel=0.1)


def test_training_learns_depth_patterns_on_held_out_episodes(tmp_path):
    frames, labels, episodes = corridor_frames()
    config = TrainConfig(epochs=6, patience=3, batch_size=32, progress=False, model=SMALL)
    result = train_perception(frames, labels, episodes, config)

    majority = torch.bincount(labels).max().item() / len(labels)
    assert result.val_accuracy >= 0.75 > majority + 0.3
    assert not set(result.train_episodes) & set(result.val_episodes)
    n_val = sum(int(e in result.val_episodes) for e in episodes.tolist())
    assert result.confusion.shape == (3, 3) and result.confusion.sum().item() == n_val
    # The returned model is the best epoch's, not the last one's.
    best = max(h["val_accuracy"] for h in result.history)
    assert result.val_accuracy == best == result.history[result.best_epoch - 1]["val_accuracy"]
    val_mask = torch.isin(episodes, torch.tensor(result.val_episodes))
    _, accuracy, confusion = evaluate(result.model, frames[val_mask], labels[val_mask])
    assert accuracy == result.val_accuracy and torch.equal(confusion, result.confusion)

    # The summary survives a weights_only checkpoint, and the plot is a PNG.
    path = save_checkpoint(tmp_path / "p.pt", result.model, info=result.info())
    assert read_checkpoint(path)["info"]["val_accuracy"] == result.val_accuracy
    assert load_checkpoint(path).config == SMALL
    png = plot_training(result, tmp_path / "plots" / "training.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_early_stopping_and_seeded_reproducibility():
    frames, labels, episodes = corridor_frames(n_episodes=6, per_episode=4)
    config = TrainConfig(epochs=10, patience=2, lr=0.0, progress=False, model=SMALL)
    result = train_perception(frames, labels, episodes, config)
    assert len(result.history) == 3  # lr 0: epoch 1 stays best, stop after 2 more
    again = train_perception(frames, labels, episodes, config)
    assert again.history == result.history


@pytest.mark.parametrize(
    "change,match",
    [
        (lambda f, l, e: (f[:, :100], l, e), r"frames must be \(N, 120, 160\).*\(24, 100, 160\)"),
        (lambda f, l, e: (f, l + 1, e), r"labels must be in 0\.\.2.*\[3\]"),
        (lambda f, l, e: (f, l[:-1], e), r"labels must have shape \(24,\)"),
        (lambda f, l, e: (f, l, e.float()), "episodes must be an integer tensor"),
    ],
)
def test_bad_inputs_are_named(change, match):
    frames, labels, episodes = change(*corridor_frames(n_episodes=6, per_episode=4))
    with pytest.raises(ValueError, match=match):
        train_perception(frames, labels, episodes, TrainConfig(progress=False, model=SMALL))


def test_train_perception_cli_entry_on_a_tiny_recording(tmp_path):
    import argparse

    from torchrl_explore.envs.corridor_env import EnvConfig
    from torchrl_explore.perception.cli import add_train_perception_arguments, train_perception_main
    from torchrl_explore.teleop.session import run_teleop

    data = tmp_path / "tiny.mcap"
    run_teleop("straight_corridor", steps=30, out=data, seed=0, progress=False,
               env=EnvConfig(start="route", max_episode_steps=10))
    parser = argparse.ArgumentParser()
    add_train_perception_arguments(parser)
    args = parser.parse_args(["--data", str(data), "--out", str(tmp_path / "p.pt"), "--epochs", "1", "--no-progress"])
    summary = train_perception_main(args)
    assert summary["frames"] == 30 and summary["episodes"] >= 3 and summary["epochs"] == 1
    info = read_checkpoint(tmp_path / "p.pt")["info"]
    assert info["data"] == [str(data)] and info["worlds"] == ["straight_corridor"]
    assert info["val_accuracy"] == summary["val_accuracy"]
    assert (tmp_path / "p_training.png").read_bytes()[:4] == b"\x89PNG"
    assert load_checkpoint(tmp_path / "p.pt").config == PerceptionConfig()


def test_evaluate_perception_cli_reports_accuracy_recall_and_confusion(tmp_path):
    import json

    from torchrl_explore.cli import main
    from torchrl_explore.perception.checkpoint import save_checkpoint
    from torchrl_explore.perception.model import PerceptionNet
    from torchrl_explore.teleop import run_teleop

    data = tmp_path / "rec.mcap"
    run_teleop("circular_corridor", "expert", steps=40, out=data, progress=False)
    ckpt = save_checkpoint(tmp_path / "p.pt", PerceptionNet())
    assert main(["evaluate-perception", "--checkpoint", str(ckpt), "--data", str(data),
                 "--json", str(tmp_path / "r.json")]) == 0
    report = json.loads((tmp_path / "r.json").read_text())
    confusion = torch.tensor(report["confusion"])
    assert report["frames"] == 40 and confusion.sum() == 40
    assert report["accuracy"] == pytest.approx(confusion.diagonal().sum().item() / 40)
    assert set(report["recall"]) == {"left", "forward", "right"}


def test_training_never_keeps_a_subnormal_weight(monkeypatch):
    """Weights that drift to subnormal floats (slow on a CPU) are set to 0 after every step; the
    others are untouched (lr 0: nothing else changes them)."""
    from torchrl_explore.perception import train as train_module

    planted = {}

    class Planted(train_module.PerceptionNet):
        def __init__(self, config):
            super().__init__(config)
            with torch.no_grad():
                self.head[-1].weight[0, :4] = 1e-40
            planted["weight"] = self.head[-1].weight.detach().clone()

    monkeypatch.setattr(train_module, "PerceptionNet", Planted)
    frames, labels, episodes = corridor_frames(n_episodes=6, per_episode=4)
    result = train_perception(frames, labels, episodes, TrainConfig(epochs=1, lr=0.0, progress=False, model=SMALL))
    weight, before = result.model.head[-1].weight.detach(), planted["weight"]
    assert before[0, :4].eq(1e-40).all() and torch.equal(weight[0, :4], torch.zeros(4))
    assert torch.equal(weight[:, 4:], before[:, 4:]) and torch.equal(weight[1:], before[1:])
