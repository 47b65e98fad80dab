"""Left-right symmetry by construction: mirror-symmetric CNN kernels and the symmetric control network."""

from __future__ import annotations

import pytest
import torch

from torchrl_explore.control.network import ControlNet, make_actor
from torchrl_explore.control.recipe import load_recipe
from torchrl_explore.perception import (
    PerceptionConfig, PerceptionNet, TrainConfig, is_mirror_symmetric, save_checkpoint, symmetrize_kernels_,
    train_perception,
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
    recipe = load_recipe("explorer")
    out = tmp_path / "run"
    with pytest.raises(ValueError, match="mirror_symmetric needs a perception CNN with left-right symmetric kernels"):
        recipe.main(["--out", str(out), "--set", "mirror_symmetric=true"])  # the shipped CNN is not symmetric
    plain = save_checkpoint(tmp_path / "plain.pt", PerceptionNet())
    with pytest.raises(ValueError, match=f"{plain} has none"):
        recipe.main(["--out", str(out), "--perception", str(plain), "--set", "mirror_symmetric=true"])
    with pytest.raises(ValueError, match="mirror_symmetric needs frozen features"):
        recipe.main(["--out", str(out), "--set", "mirror_symmetric=true", "--set", "finetune_perception=true"])
    assert not out.exists()


def test_the_symmetric_cnn_in_data_is_symmetric_and_the_recipe_takes_it():
    """``data/perception_symmetric.pt`` (README, The explorer) is what ``--perception`` needs for
    ``mirror_symmetric``: the recipe's own check accepts it."""
    from pathlib import Path

    from torchrl_explore.control.recipe import _check_mirror_symmetric
    from torchrl_explore.perception.checkpoint import load_checkpoint

    path = Path(__file__).resolve().parents[1] / "data" / "perception_symmetric.pt"
    net = load_checkpoint(path)
    assert is_mirror_symmetric(net)
    x = _frames()
    assert torch.allclose(net.features(x.flip(-1)), net.features(x).flip(-1), atol=1e-5)
    _check_mirror_symmetric(str(path))  # raises for a CNN that is not
