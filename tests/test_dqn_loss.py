"""The paper preset's DQN loss against Algorithm 1, on a batch built by hand."""

from __future__ import annotations

import torch
from tensordict import TensorDict

from torchrl_explore.control.config import preset
from torchrl_explore.control.loss import algorithm1_targets, algorithm1_loss, make_loss
from torchrl_explore.control.network import FEATURE_SHAPE, make_actor


def _batch():
    torch.manual_seed(0)
    n = 4
    # rows: 0 ordinary, 1 terminal (crash), 2 truncated by the time limit (must bootstrap), 3 ordinary
    terminated = torch.tensor([[False], [True], [False], [False]])
    truncated = torch.tensor([[False], [False], [True], [False]])
    return TensorDict(
        {
            "features": torch.rand(n, *FEATURE_SHAPE),
            "action": torch.tensor([0, 1, 2, 1]),
            "next": {
                "features": torch.rand(n, *FEATURE_SHAPE),
                "reward": torch.tensor([[1.0], [-50.0], [1.0], [1.0]]),
                "terminated": terminated,
                "truncated": truncated,
                "done": terminated | truncated,
            },
        },
        batch_size=[n],
    )


def test_paper_loss_targets_and_gradient_match_algorithm1():
    config = preset("paper")
    assert config.target_update == 0 and config.gamma == 0.85 and config.loss == "caffe_l2"
    torch.manual_seed(0)  # the weights, and so the float32 rounding the exact checks meet, must not depend on test order
    actor = make_actor(config.hidden)
    loss_module, updater = make_loss(actor, config)
    assert updater is None  # no target network in the paper
    batch = _batch()
    net = actor.module[0].module  # the ControlNet inside the QValueActor

    # Algorithm 1 by hand, with the same (current) weights.
    q = net(batch["features"])
    q_sa = q.gather(-1, batch["action"].unsqueeze(-1))
    with torch.no_grad():
        next_q = net(batch["next", "features"])
    y = algorithm1_targets(batch["next", "reward"], batch["next", "terminated"], next_q, config.gamma)
    assert y[1].item() == -50.0  # terminal: y = r
    assert y[2].item() == torch.tensor(1.0 + 0.85 * next_q[2].max().item()).item()  # truncated bootstraps
    expected = 0.5 * ((y.detach() - q_sa) ** 2).mean()  # Caffe EuclideanLoss = 1/(2N) sum of squares

    # The value estimator's targets are Algorithm 1's.
    td = batch.clone()
    target = loss_module.value_estimator.value_estimate(td)
    assert torch.allclose(target, y, atol=1e-6)

    # The loss equals it, and its gradient is that of a fixed target (none flows through y).
    got = algorithm1_loss(loss_module, batch.clone(), config)
    assert torch.allclose(got, expected, atol=1e-6)
    grads_got = torch.autograd.grad(got, list(loss_module.value_network_params.values(True, True)))
    grads_expected = torch.autograd.grad(expected, list(net.parameters()))
    for g_got, g_exp in zip(grads_got, grads_expected):
        assert torch.allclose(g_got, g_exp, atol=1e-6)
    # A target that let the gradient through would give other gradients (so the check can fail).
    q_sa = net(batch["features"]).gather(-1, batch["action"].unsqueeze(-1))
    leaky_y = batch["next", "reward"] + config.gamma * (~batch["next", "terminated"]).float() * net(
        batch["next", "features"]).max(-1, keepdim=True).values
    leaky_grads = torch.autograd.grad(0.5 * ((leaky_y - q_sa) ** 2).mean(), list(net.parameters()))
    assert not all(torch.allclose(a, b, atol=1e-6) for a, b in zip(leaky_grads, grads_expected))


def test_tuned_preset_has_target_network_and_double_dqn():
    config = preset("tuned")
    loss_module, updater = make_loss(make_actor(config.hidden), config)
    assert updater is not None and loss_module.double_dqn and loss_module.delay_value


def test_expert_margin_loss_is_dqfds_and_pulls_the_greedy_command_to_the_experts():
    from torchrl_explore.control.loss import EXPERT_KEY, EXPERT_MARGIN, expert_margin_loss

    torch.manual_seed(0)
    config = preset("tuned", expert_margin=1.0)
    actor = make_actor(config.hidden)
    loss_module, _ = make_loss(actor, config)
    batch = _batch()
    expert = torch.tensor([2, 0, 1, 2])
    batch.set(EXPERT_KEY, expert)
    net = actor.module[0].module

    q = net(batch["features"]).detach()
    by_hand = ((q + EXPERT_MARGIN * (torch.arange(3) != expert[:, None])).max(-1).values
               - q.gather(-1, expert[:, None])[:, 0]).mean()
    assert torch.allclose(expert_margin_loss(loss_module, batch), by_hand)
    dqn_only = algorithm1_loss(loss_module, batch, config.replace(expert_margin=0.0))
    assert torch.allclose(algorithm1_loss(loss_module, batch, config), dqn_only + by_hand)

    # Gradient steps on the margin alone reach the online weights: the greedy commands become the expert's.
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=1e-3)
    for _ in range(100):
        optimizer.zero_grad()
        expert_margin_loss(loss_module, batch).backward()
        optimizer.step()
    assert torch.equal(net(batch["features"]).argmax(-1), expert)
    assert expert_margin_loss(loss_module, batch).item() == 0.0  # every lead now exceeds the margin


def test_expert_margin_must_not_be_negative():
    import pytest

    with pytest.raises(ValueError, match="expert_margin must be >= 0"):
        preset("tuned", expert_margin=-1.0)
