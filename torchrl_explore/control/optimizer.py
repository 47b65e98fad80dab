"""The optimiser and its learning-rate schedule (the paper: SGD with momentum, lr x0.1 every 10,000 steps)."""

from __future__ import annotations

from torch import nn, optim

from .config import DQNConfig


def make_optimizer(module: nn.Module, config: DQNConfig) -> tuple[optim.Optimizer, optim.lr_scheduler.StepLR]:
    """SGD (momentum) or Adam over ``module``'s parameters, and the step schedule.

    ``fused``: one kernel for the whole parameter update, about half the time of the default on a CPU.
    """
    if config.optimizer == "sgd":
        optimizer = optim.SGD(module.parameters(), lr=config.lr, momentum=config.momentum, fused=True)
    else:
        optimizer = optim.Adam(module.parameters(), lr=config.lr, fused=True)
    scheduler = optim.lr_scheduler.StepLR(optimizer, step_size=config.lr_step, gamma=config.lr_gamma)
    return optimizer, scheduler


__all__ = ["make_optimizer"]
