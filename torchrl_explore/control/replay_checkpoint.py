"""Incremental replay-buffer checkpoints: each checkpoint saves only the transitions written since
the previous one.

``TensorDictReplayBuffer.dumps`` writes the whole storage (5,000 transitions of two 64x15x20
feature maps: 768 MB) at every checkpoint; at the paper's one checkpoint per 300 iterations that
is most of a run's time. A ring buffer's content is fully determined by its last ``capacity``
writes and its write count, so the checkpoint keeps the deltas that cover those writes and the
restore replays them into the same slots (same cursor, same write count) the buffer had.

Which deltas a checkpoint needs is worked out from the previous checkpoint's record, never from
the files in the folder: a run killed after writing a delta but before naming its checkpoint
leaves that delta behind, and it must not be mistaken for part of the buffer later.

A delta is written, and read back, :data:`DELTA_FRAMES` transitions at a time (one file each):
a checkpoint then needs memory for one such piece beside the buffer, not a copy of the whole
buffer (40,000 frames of feature maps are 6 GB).
"""

from __future__ import annotations

import errno
import shutil
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase

from ..compat import restore_writer_position
from ..fileio import atomic_path, remove_temporaries

#: Transitions per delta file (about 300 MB of two 64x15x20 feature maps each).
DELTA_FRAMES = 2048


class ReplayDeltas:
    """The delta files of one run's replay buffer, in ``folder``.

    Args:
        folder: where ``delta_<start>_<end>.pt`` files live (the run folder's ``replay/``).
    """

    def __init__(self, folder: Path):
        self.folder = Path(folder)

    def save(self, buffer, previous: dict | None) -> dict:
        """Write the transitions written since the ``previous`` record (``None``: since the
        start); returns what a checkpoint must record to restore the buffer (the delta files it
        needs, the write count, the sampler state)."""
        capacity = buffer.storage.max_size
        end = buffer.write_count
        since = previous["write_count"] if previous else 0
        start = max(since, end - capacity)
        needed = [name for name in (previous["deltas"] if previous else []) if _span(name)[1] > end - capacity]
        if end > start:
            self._check_disk_space(buffer.storage[torch.arange(start, start + 1) % capacity].bytes() * (end - start))
        for first in range(start, end, DELTA_FRAMES):
            last = min(first + DELTA_FRAMES, end)
            data: TensorDictBase = buffer.storage[torch.arange(first, last) % capacity]
            name = f"delta_{first:07d}_{last:07d}.pt"
            with atomic_path(self.folder / name, crash_points=True) as tmp:
                torch.save(data.to_dict(), tmp)
            needed.append(name)
        return {"deltas": needed, "write_count": end, "sampler": buffer.sampler.state_dict()}

    def _check_disk_space(self, need: int) -> None:
        """Refuse a checkpoint the disk cannot hold, before writing any of it: torch.save on a full
        disk fails with a zip writer's "unexpected pos", which does not say what ran out."""
        self.folder.mkdir(parents=True, exist_ok=True)
        free = shutil.disk_usage(self.folder).free
        if free < need * 1.05:
            raise OSError(errno.ENOSPC, f"not enough disk space for the replay checkpoint in {self.folder}: its new "
                          f"transitions need about {need / 1e9:.2f} GB, {free / 1e9:.2f} GB are free. The checkpoints "
                          f"already written are intact: free some space and resume the run (--resume RUN)")

    def prune(self, keep: set[str]) -> None:
        """Delete the delta files that no checkpoint in ``keep`` needs, and the temporary files
        of writes a killed process never finished."""
        for path in self.folder.glob("delta_*.pt"):
            if path.name not in keep:
                path.unlink(missing_ok=True)
        remove_temporaries(self.folder, "delta_*")

    def missing(self, record: dict) -> list[str]:
        """The delta files ``record`` needs that are not in the folder."""
        return [name for name in record["deltas"] if not (self.folder / name).exists()]

    def load(self, buffer, record: dict) -> None:
        """Rebuild ``buffer`` (empty, same capacity) as it was when ``record`` was saved."""
        capacity = buffer.storage.max_size
        end = record["write_count"]
        live = min(end, capacity)
        if live == 0:
            return
        missing = self.missing(record)
        if missing:
            raise FileNotFoundError(f"replay checkpoint file {self.folder / missing[0]} is missing; "
                                    f"the run cannot resume bit for bit")
        spans = [_span(name) for name in record["deltas"]]
        covered = spans[-1][1] - max(spans[0][0], end - live)
        chained = all(a[1] == b[0] for a, b in zip(spans, spans[1:]))
        if not chained or spans[0][0] > end - live or spans[-1][1] != end:
            raise ValueError(f"replay checkpoint in {self.folder} covers {covered if chained else 'a broken chain'} of "
                             f"the {live} transitions it needs")
        restore_writer_position(buffer.writer, cursor=(end - live) % capacity, write_count=end - live)
        for name, (start, stop) in zip(record["deltas"], spans):  # one delta file in memory at a time
            if stop <= end - live:
                continue
            data = TensorDict(torch.load(self.folder / name, map_location="cpu", weights_only=True), batch_size=[stop - start])
            buffer.extend(data[max(end - live - start, 0):])
        buffer.sampler.load_state_dict(record["sampler"])


def _span(name: str) -> tuple[int, int]:
    _, start, end = Path(name).stem.split("_")
    return int(start), int(end)
