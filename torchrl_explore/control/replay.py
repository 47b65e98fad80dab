"""The replay buffer: TorchRL's ``TensorDictReplayBuffer``, uniform (the paper's) or prioritised."""

from __future__ import annotations

from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

from .config import DQNConfig
from .prioritized import make_prioritized_sampler


def make_buffer(config: DQNConfig, device="cpu") -> TensorDictReplayBuffer:
    """``buffer_size`` transitions on ``device``, sampled ``batch_size`` at a time; uniformly
    unless ``config.prioritized``."""
    sampler = make_prioritized_sampler(config.buffer_size) if config.prioritized else RandomSampler()
    return TensorDictReplayBuffer(storage=LazyTensorStorage(config.buffer_size, device=device),
                                  sampler=sampler, batch_size=config.batch_size)


__all__ = ["make_buffer"]
