"""Left-right symmetry by construction: mirror-symmetric CNN kernels and the symmetric control network."""

from __future__ import annotations

import pytest
import torch

from torchrl_explore.control.network import ControlNet, make_actor
from torchrl_explore.control.recipe import load_recipe
from torchrl_explore.perception import (
    SHIPPED_PERCEPTION, SHIPPED_SYMMETRIC_PERCEPTION, PerceptionConfig, PerceptionNet, TrainConfig, is_mirror_symmetric,
    save_checkpoint, symmetrize_kernels_, train_perception,
)
from torchrl_explore.perception.model import preprocess_depth

MIRROR = [2, 1, 0]


def _frames(n=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    return preprocess_depth(0.5 + 4 * torch.rand(n, 120, 160, generator=g), PerceptionConfig())


def test_symmetric_kernels_make_the_features_of_a_mirrored_frame_the_mirrored_features():
    torch.manual_seed(0)
    net = PerceptionNet().eval()
    x = _frames()
    # an ordinary CNN: its features of a mirrored frame are not its features mirrored
    assert not is_mirror_symmetric(net)
    assert (net.features(x.flip(-1)) - net.features(x).flip(-1)).abs().max() > 1e-2
    symmetrize_kernels_(net)
    assert is_mirror_symmetric(net)
    assert torch.allclose(net.features(x.flip(-1)), net.features(x).flip(-1), atol=1e-6)


def test_training_with_mirror_symmetric_keeps_every_kernel_symmetric():
    from test_perception_train import SMALL, corridor_frames

    frames, labels, episodes = corridor_frames(n_episodes=6, per_episode=8)
    settings = dict(epochs=1, batch_size=16, progress=False, model=SMALL)
    assert is_mirror_symmetric(train_perception(frames, labels, episodes, TrainConfig(**settings, mirror_symmetric=True)).model)
    assert not is_mirror_symmetric(train_perception(frames, labels, episodes, TrainConfig(**settings)).model)


@pytest.mark.parametrize("last_action", [False, True])
def test_the_symmetric_network_gives_a_mirrored_state_the_q_values_with_left_and_right_swapped(last_action):
    torch.manual_seed(0)
    features = torch.rand(5, 64, 15, 20)
    last = torch.tensor([0, 1, 2, 3, 0])
    mirrored_last = torch.tensor([2, 1, 0, 3, 2])
    for symmetric in (True, False):
        net = ControlNet((32, 16, 8), last_action=last_action, mirror_symmetric=symmetric)
        q = net(features, *([last] if last_action else []))
        q_mirror = net(features.flip(-1), *([mirrored_last] if last_action else []))
        assert q.shape == (5, 3)
        # exact for the symmetric network; far from it for the plain one (so the check can fail)
        assert torch.allclose(q, q_mirror[:, MIRROR], atol=1e-6) == symmetric
    assert net(features[0], *([last[0]] if last_action else [])).shape == (3,)  # unbatched too


def test_the_symmetric_network_is_refused_where_it_cannot_hold(tmp_path):
    with pytest.raises(ValueError, match="mirror_symmetric needs frozen features"):
        make_actor((8, 8, 8), PerceptionNet(), mirror_symmetric=True)
    recipe = load_recipe("explorer")  # its preset has mirror_symmetric on
    out = tmp_path / "run"
    with pytest.raises(ValueError, match=f"{SHIPPED_PERCEPTION} has none"):  # the plain shipped CNN
        recipe.main(["--out", str(out), "--perception", str(SHIPPED_PERCEPTION)])
    plain = save_checkpoint(tmp_path / "plain.pt", PerceptionNet())
    with pytest.raises(ValueError, match=f"{plain} has none"):
        load_recipe("circular_corridor").main(["--out", str(out), "--perception", str(plain), "--set",
                                               "mirror_symmetric=true"])
    with pytest.raises(ValueError, match="mirror_symmetric needs frozen features"):
        recipe.main(["--out", str(out), "--set", "finetune_perception=true"])
    assert not out.exists()


def test_the_shipped_symmetric_cnn_is_symmetric_and_the_default_of_a_symmetric_network(tmp_path):
    """``SHIPPED_SYMMETRIC_PERCEPTION`` is what ``mirror_symmetric`` needs, and a recipe takes it
    when no ``--perception`` is given; without ``mirror_symmetric`` the plain shipped CNN."""
    from torchrl_explore.control.recipe import _check_mirror_symmetric, open_run
    from torchrl_explore.perception.checkpoint import load_checkpoint

    net = load_checkpoint(SHIPPED_SYMMETRIC_PERCEPTION)
    assert is_mirror_symmetric(net)
    x = _frames()
    assert torch.allclose(net.features(x.flip(-1)), net.features(x).flip(-1), atol=1e-5)
    _check_mirror_symmetric(str(SHIPPED_SYMMETRIC_PERCEPTION))  # raises for a CNN that is not
    kwargs = dict(world="random", default_preset="explorer", description="", backend="batched")
    run = open_run(["--out", str(tmp_path / "a"), "--no-progress"], **kwargs)
    assert run.perception == str(SHIPPED_SYMMETRIC_PERCEPTION)
    run = open_run(["--out", str(tmp_path / "b"), "--set", "mirror_symmetric=false"], **kwargs)
    assert run.perception is None  # the plain shipped weights
