"""The perception CNN, its preprocessing and its checkpoints."""

import math

import pytest
import torch

from torchrl_explore.perception import checkpoint as ckpt
from torchrl_explore.perception import (
    CheckpointError,
    PerceptionConfig,
    PerceptionNet,
    load_checkpoint,
    preprocess_depth,
    read_checkpoint,
    save_checkpoint,
    shipped_checkpoint,
)

TINY = PerceptionConfig(channels=(4, 4, 8))


def test_default_network_is_the_papers_shape():
    net = PerceptionNet()
    x = preprocess_depth(torch.rand(5, 120, 160) * 4.5, net.config)
    maps = net.features(x)
    assert maps.shape == (5, 64, 15, 20) and maps.dtype == torch.float32
    assert (maps >= 0).all()  # last stage ends in a ReLU
    assert net(x).shape == (5, 3)
    first = net.trunk[0]
    assert (first.out_channels, first.kernel_size, first.padding) == (32, (5, 5), (2, 2))
    # conv -> pool -> ReLU, three times
    kinds = [type(m).__name__ for m in net.trunk]
    assert kinds == ["Conv2d", "MaxPool2d", "ReLU"] * 3


@pytest.mark.parametrize("channels,kernels", [((8, 16), (5, 3)), ((12,), (3,))])
def test_feature_shape_follows_config(channels, kernels):
    config = PerceptionConfig(channels=channels, kernel_sizes=kernels)
    net = PerceptionNet(config)
    maps = net.features(torch.zeros(2, 1, 120, 160))
    assert tuple(maps.shape[1:]) == config.feature_shape
    assert config.feature_shape[0] == channels[-1]
    assert net.head[-1].in_features == math.prod(config.feature_shape)


def test_features_output_is_contiguous_and_matches_plain_layout():
    """The channels-last speed-up must not change the numbers."""
    net = PerceptionNet(TINY)
    x = torch.rand(3, 1, 120, 160)
    maps = net.features(x)
    assert maps.is_contiguous()
    reference = x
    for module in net.trunk:
        reference = torch.nn.functional.conv2d(reference, module.weight.contiguous(), module.bias, padding=module.padding) \
            if isinstance(module, torch.nn.Conv2d) else module(reference)
    torch.testing.assert_close(maps, reference)


def test_features_reject_raw_frames_with_the_shapes():
    with pytest.raises(ValueError, match=r"\(N, 1, 120, 160\).*\(2, 120, 160\)"):
        PerceptionNet(TINY).features(torch.zeros(2, 120, 160))


@pytest.mark.parametrize("policy,fill", [("zero", 0.0), ("max_range", 1.0)])
def test_preprocess_invalid_pixels_clamp_and_scale(policy, fill):
    config = PerceptionConfig(invalid=policy)
    depth = torch.full((2, 120, 160), 2.25, dtype=torch.float64)
    bad = [float("nan"), float("inf"), float("-inf"), 0.0, -1.0]
    depth[0, 0, : len(bad)] = torch.tensor(bad, dtype=torch.float64)
    depth[1, 5, 7] = 9.0  # beyond range
    x = preprocess_depth(depth, config)
    assert x.shape == (2, 1, 120, 160) and x.dtype == torch.float32
    assert torch.isfinite(x).all() and x.min() >= 0 and x.max() <= 1
    assert x[0, 0, 0, : len(bad)].tolist() == [fill] * len(bad)
    assert x[1, 0, 5, 7].item() == 1.0
    assert x[0, 0, 50, 50].item() == pytest.approx(0.5)


def test_preprocess_rejects_wrong_shape():
    with pytest.raises(ValueError, match=r"\(\.\.\., 120, 160\), got \(120, 100\)"):
        preprocess_depth(torch.zeros(120, 100), PerceptionConfig())


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(kernel_sizes=(4, 3, 3)), "odd"),
        (dict(channels=(32, 64)), "same length"),
        (dict(height=100), "divisible"),
        (dict(invalid="nan"), "invalid must be one of"),
        (dict(max_range=0.0), "max_range"),
    ],
)
def test_config_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PerceptionConfig(**kwargs)


def test_config_dict_round_trip_and_unknown_keys():
    config = PerceptionConfig(channels=(8, 8, 16), invalid="max_range")
    assert PerceptionConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match=r"unknown keys \['colour'\]"):
        PerceptionConfig.from_dict({**config.to_dict(), "colour": 1})


def test_checkpoint_round_trip(tmp_path):
    net = PerceptionNet(TINY)
    path = save_checkpoint(tmp_path / "sub" / "p.pt", net, info={"val_accuracy": 0.9, "files": ["a.mcap"]})
    assert [p.name for p in path.parent.iterdir()] == ["p.pt"]  # no temp file left behind
    loaded = load_checkpoint(path)
    assert loaded.config == TINY and not loaded.training
    x = torch.rand(2, 1, 120, 160)
    torch.testing.assert_close(loaded(x), net.eval()(x))
    raw = torch.load(path, weights_only=True)  # plain types only
    assert raw["info"]["val_accuracy"] == 0.9 and raw["info"]["files"] == ["a.mcap"]
    assert read_checkpoint(path)["config"] == TINY.to_dict()


def test_checkpoint_of_another_architecture_loads_as_that_architecture(tmp_path):
    other = PerceptionConfig(channels=(8, 16), kernel_sizes=(3, 3))
    loaded = load_checkpoint(save_checkpoint(tmp_path / "o.pt", PerceptionNet(other)))
    assert loaded.config.feature_shape == (16, 30, 40)


def test_save_is_atomic(tmp_path, monkeypatch):
    path = save_checkpoint(tmp_path / "p.pt", PerceptionNet(TINY))
    before = path.read_bytes()

    def crash(obj, f):
        with open(f, "wb") as fh:
            fh.write(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(ckpt.torch, "save", crash)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, PerceptionNet(TINY))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["p.pt"]


class _Opaque:
    pass


def _bad_checkpoints(tmp_path):
    good = save_checkpoint(tmp_path / "good.pt", PerceptionNet(TINY))
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:2000])
    tensor = tmp_path / "tensor.pt"
    torch.save(torch.zeros(3), tensor)
    state_dict = tmp_path / "state_dict.pt"
    torch.save(PerceptionNet(TINY).state_dict(), state_dict)
    pickled = tmp_path / "pickled.pt"
    torch.save({"format": ckpt.FORMAT, "obj": _Opaque()}, pickled)
    text = tmp_path / "text.pt"
    text.write_text("not a checkpoint")
    raw = torch.load(good, weights_only=True)
    mismatched = tmp_path / "mismatched.pt"
    torch.save({**raw, "config": {**raw["config"], "channels": [4, 4, 16]}}, mismatched)
    future = tmp_path / "future.pt"
    torch.save({**raw, "version": 99}, future)
    return {
        truncated: "truncated or corrupt",
        tensor: "not a perception checkpoint",
        state_dict: "not a perception checkpoint",
        pickled: "holds a pickled test_perception_model._Opaque",
        text: "not a torch checkpoint file",
        mismatched: r"trunk\.6\.weight: checkpoint \(8, 4, 3, 3\) vs architecture \(16, 4, 3, 3\)",
        future: "version 99",
    }


def test_bad_checkpoints_give_one_clear_error_naming_the_file(tmp_path):
    for path, match in _bad_checkpoints(tmp_path).items():
        with pytest.raises(CheckpointError, match=match) as info:
            load_checkpoint(path)
        assert str(path) in str(info.value), path
        assert "\n" not in str(info.value), path  # one line, no traceback dump


def test_missing_checkpoint_and_missing_shipped_weights(tmp_path, monkeypatch):
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_checkpoint(tmp_path / "nope.pt")
    monkeypatch.setattr(ckpt, "SHIPPED_PERCEPTION", tmp_path / "data" / "perception.pt")
    with pytest.raises(FileNotFoundError, match="train-perception"):
        shipped_checkpoint()


def test_subnormal_weights_are_flushed_on_save_and_on_load(tmp_path):
    """Subnormal weights (Adam leaves some at ~1e-42) make CPU inference many times slower: a
    checkpoint is written and read without them, and nothing else changes."""
    torch.manual_seed(0)
    net = PerceptionNet(TINY)
    with torch.no_grad():
        net.trunk[3].weight[0, 0] = 1e-42
    weights = {k: v.clone() for k, v in net.state_dict().items()}
    path = save_checkpoint(tmp_path / "p.pt", net)
    saved = torch.load(path, weights_only=True)["state_dict"]
    assert torch.all(saved["trunk.3.weight"][0, 0] == 0)
    raw = torch.load(path, weights_only=True)  # a file written before the flush: read without them too
    raw["state_dict"]["trunk.3.weight"][0, 0] = 1e-42
    torch.save(raw, tmp_path / "old.pt")
    loaded = load_checkpoint(tmp_path / "old.pt").state_dict()
    tiny = torch.finfo(torch.float32).tiny
    assert not any(((v != 0) & (v.abs() < tiny)).any() for v in loaded.values())
    for k, v in weights.items():  # every normal weight as it was
        keep = v.abs() >= tiny
        assert torch.equal(loaded[k][keep], v[keep]) and torch.equal(saved[k][keep], v[keep])
