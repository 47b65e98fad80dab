"""Incremental replay-buffer checkpoints: each checkpoint saves only the transitions written since
the previous one.

``TensorDictReplayBuffer.dumps`` writes the whole storage (5,000 transitions of two 64x15x20
feature maps: 768 MB) at every checkpoint; at the paper's one checkpoint per 300 iterations that
is most of a run's time. A ring buffer's content is fully determined by its last ``capacity``
writes and its write count, so the checkpoint keeps the deltas that cover those writes and the
restore replays them into the same slots (same cursor, same write count) the buffer had.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase

from ..fileio import atomic_path


class ReplayDeltas:
    """The delta files of one run's replay buffer, in ``folder``.

    Args:
        folder: where ``delta_<start>_<end>.pt`` files live (the run folder's ``replay/``).
    """

    def __init__(self, folder: Path):
        self.folder = Path(folder)

    def save(self, buffer, since: int) -> dict:
        """Write the transitions written after write count ``since``; returns what a checkpoint
        must record to restore the buffer (the files it needs, writer and sampler state)."""
        capacity = buffer.storage.max_size
        end = buffer.write_count
        start = max(since, end - capacity)
        if end > start:
            slots = torch.arange(start, end) % capacity
            data: TensorDictBase = buffer.storage[slots]
            with atomic_path(self.folder / f"delta_{start:07d}_{end:07d}.pt") as tmp:
                torch.save(data.to_dict(), tmp)
        needed = [p.name for p in self._deltas() if _span(p)[1] > end - capacity and _span(p)[1] <= end]
        return {"deltas": needed, "write_count": end, "sampler": buffer.sampler.state_dict()}

    def prune(self, keep: list[str]) -> None:
        """Delete delta files that no checkpoint in ``keep`` needs."""
        for path in self._deltas():
            if path.name not in keep:
                path.unlink(missing_ok=True)

    def load(self, buffer, record: dict) -> None:
        """Rebuild ``buffer`` (empty, same capacity) as it was when ``record`` was saved."""
        capacity = buffer.storage.max_size
        end = record["write_count"]
        live = min(end, capacity)
        if live == 0:
            return
        parts = []
        for name in record["deltas"]:
            path = self.folder / name
            if not path.exists():
                raise FileNotFoundError(f"replay checkpoint file {path} is missing; the run cannot resume bit for bit")
            data = torch.load(path, map_location="cpu", weights_only=True)
            parts.append((_span(path), TensorDict(data, batch_size=[_span(path)[1] - _span(path)[0]])))
        transitions = torch.cat([td for _, td in parts])
        first = parts[0][0][0]
        transitions = transitions[end - live - first:]
        if transitions.shape[0] != live:
            raise ValueError(f"replay checkpoint in {self.folder} covers {transitions.shape[0]} of the "
                             f"{live} transitions it needs")
        buffer.writer.load_state_dict({"_cursor": (end - live) % capacity, "_write_count": end - live})
        buffer.extend(transitions)
        buffer.sampler.load_state_dict(record["sampler"])

    def _deltas(self) -> list[Path]:
        return sorted(self.folder.glob("delta_*.pt"))


def _span(path: Path) -> tuple[int, int]:
    _, start, end = path.stem.split("_")
    return int(start), int(end)
