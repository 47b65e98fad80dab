"""The current frame's features pooled before the control network (``DQNConfig.state_pool``): the
pooling, the network's input, its mirror symmetry, the policy file, the option's checks and its bench."""

from __future__ import annotations

import json

import pytest
import torch

from torchrl_explore.commands import MIRRORED
from torchrl_explore.control import actor_for, run_folder
from torchrl_explore.control.config import preset
from torchrl_explore.control.network import FEATURE_SHAPE, ControlNet, control_net
from torchrl_explore.control.run_folder import RunFolderError
from torchrl_explore.transforms import pool_features

POOL = (3, 2)


def test_pooling_by_rows_and_columns_averages_its_cells():
    x = torch.rand(2, *FEATURE_SHAPE)
    pooled = pool_features(x, POOL)
    assert pooled.shape == (2, 64, 5, 10)
    assert torch.allclose(pooled[1, 7, 4, 9], x[1, 7, 12:15, 18:20].mean())
    assert torch.allclose(pool_features(x.flip(-1), POOL), pooled.flip(-1))
    with pytest.raises(ValueError, match="15 x 20 maps do not split into 4 x 2 cells"):
        pool_features(x, (4, 2))


@pytest.mark.parametrize("history", [(), (8,)])
def test_the_network_reads_the_pooled_frame_only_and_stays_mirror_symmetric(history):
    torch.manual_seed(0)
    features, last = torch.rand(5, *FEATURE_SHAPE), torch.tensor([0, 1, 2, 3, 0])
    memory = [torch.rand(5, len(history), 64, 3, 4)] if history else []
    net = ControlNet((32, 16, 8), last_action=True, mirror_symmetric=True, history=history, state_pool=POOL)
    assert net.mlp[0].weight.shape == (32, 64 * 5 * 10 + len(history) * 64 * 3 * 4)
    q = net(features, last, *memory)
    # Detail inside a cell is averaged away; the cells' means are what it reads.
    shuffled = features.clone()
    shuffled[..., 0:3, 0:2] = shuffled[..., 0:3, 0:2].flip(-1).flip(-2)
    assert torch.allclose(net(shuffled, last, *memory), q, atol=1e-6)
    assert not torch.allclose(net(features + (torch.arange(20) < 2) * 0.5, last, *memory), q)
    q_mirror = net(features.flip(-1), torch.tensor(MIRRORED)[last], *(m.flip(-1) for m in memory))
    assert torch.allclose(q, q_mirror[:, [2, 1, 0]], atol=1e-6)


def test_a_policy_file_keeps_the_pooling(tmp_path):
    config = preset("tuned").replace(hidden=(8, 8, 8), state_pool=[3, 2])  # a list, as config.json gives it
    assert config.state_pool == POOL
    actor = actor_for(config)
    path = run_folder.save_policy(tmp_path, actor, config, None, "circular_corridor")
    _, loaded, _ = run_folder.load_policy(path)
    assert control_net(loaded).state_pool == POOL
    x = torch.rand(4, *FEATURE_SHAPE)
    assert torch.allclose(loaded.module[0].module(x), control_net(actor)(x))


def test_a_policy_file_with_a_kernel_that_does_not_tile_the_maps_is_refused(tmp_path):
    config = preset("tuned").replace(hidden=(8, 8, 8), state_pool=POOL)
    path = run_folder.save_policy(tmp_path, actor_for(config), config, None, "circular_corridor")
    payload = torch.load(path, weights_only=True)
    payload["state_pool"] = [4, 2]
    torch.save(payload, path)
    with pytest.raises(RunFolderError, match=r"policy.pt: .*split the 15 x 20 feature maps.*\[4, 2\]"):
        run_folder.load_policy(path)


@pytest.mark.parametrize("bad", [[3], [4, 2], [3, 2.0], [0, 2], [True, 2], "32", 3])
def test_a_state_pool_that_is_not_two_cell_sizes_tiling_the_maps_is_refused(bad):
    with pytest.raises(ValueError, match="DQNConfig.state_pool: a pooling kernel must be"):
        preset("explorer", state_pool=bad)


def test_the_control_bench_times_both_states(capsys):
    from torchrl_explore.cli import main

    assert main(["bench", "control", "--steps", "2", "--rounds", "1", "--memory", "100", "--robots", "4"]) == 0
    report = json.loads(capsys.readouterr().out)["settings"]
    assert {pool: r["first_layer_inputs"] for pool, r in report.items()} == {"[]": 21504, "[3,2]": 5504}
    assert all(r["updates_per_s"] > 0 and r["policy_ms"] > 0 for r in report.values())
