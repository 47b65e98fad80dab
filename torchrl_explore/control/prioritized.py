"""Prioritised replay that works with the installed torch.

TorchRL's ``PrioritizedSampler`` keeps its priorities in C++ segment trees from
``torchrl._torchrl``; the torchrl 0.15.0 wheel's extension does not load against torch 2.13
(an undefined symbol), so the sampler cannot even be built. :func:`make_prioritized_sampler`
returns TorchRL's own sampler where the extension loads, and otherwise the same class with the
two trees replaced by flat tensors (O(capacity) per query: microseconds at the paper's 5,000).
Everything else, including ``TensorDictReplayBuffer.update_tensordict_priority`` and the
importance weights ``DQNLoss`` reads, is TorchRL's.
"""

from __future__ import annotations

import torch
from torchrl.data import PrioritizedSampler

from ..compat import sampler_tree_keys


class _FlatTree:
    """The segment-tree interface ``PrioritizedSampler`` uses, over one float64 tensor."""

    def __init__(self, values: torch.Tensor, reduce: str):
        self.values = values
        self.reduce = reduce

    def __getitem__(self, index):
        return self.values[torch.as_tensor(index, dtype=torch.long)]

    def __setitem__(self, index, value):
        self.values[torch.as_tensor(index, dtype=torch.long)] = torch.as_tensor(value, dtype=torch.float64)

    def query(self, start: int, end: int) -> float:
        part = self.values[start:end]
        return float(part.sum() if self.reduce == "sum" else part.min())

    def scan_lower_bound(self, mass) -> torch.Tensor:
        """First index whose prefix sum exceeds each ``mass`` (inverse-CDF sampling)."""
        return torch.searchsorted(self.values.cumsum(0), torch.as_tensor(mass, dtype=torch.float64), right=True)


class TensorPrioritizedSampler(PrioritizedSampler):
    """TorchRL's ``PrioritizedSampler`` with flat-tensor trees (see the module docstring)."""

    def _init(self) -> None:
        self._sum_tree = _FlatTree(torch.zeros(self._max_capacity, dtype=torch.float64), "sum")
        # Unwritten slots must not be the minimum: the C++ min-tree starts at +inf too.
        self._min_tree = _FlatTree(torch.full((self._max_capacity,), float("inf"), dtype=torch.float64), "min")

    def state_dict(self) -> dict:
        state = super().state_dict()
        for key in sampler_tree_keys:
            state[key] = getattr(self, key).values.clone()
        return state

    def load_state_dict(self, state_dict: dict) -> None:
        state = dict(state_dict)
        for key, reduce in zip(sampler_tree_keys, ("sum", "min")):
            state[key] = _FlatTree(state[key], reduce)
        super().load_state_dict(state)


def make_prioritized_sampler(capacity: int, alpha: float = 0.6, beta: float = 0.4) -> PrioritizedSampler:
    """TorchRL's ``PrioritizedSampler`` if its C++ trees load here, else :class:`TensorPrioritizedSampler`."""
    try:
        return PrioritizedSampler(capacity, alpha=alpha, beta=beta)
    except RuntimeError:
        return TensorPrioritizedSampler(capacity, alpha=alpha, beta=beta)
