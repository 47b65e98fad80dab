"""A torch ``Dataset`` of labelled depth frames from one or many recordings, cached as tensors.

The MCAP reader streams and has no random access, so every frame is read once at construction
into three tensors; training then indexes them directly. 10,000 frames of 160 x 120 take 0.77 GB.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from .errors import DatasetError
from .messages import LABEL_NAMES, Topics
from .reader import read_recording


class TeleopDataset(Dataset):
    """Labelled depth frames of teleop recordings (or imported bags).

    Attributes:
        frames: (N, H, W) float32 metres; pixels with no reading are ``invalid_depth``.
        labels: (N,) int64, 0 left / 1 forward / 2 right.
        episodes: (N,) int64 episode ids, unique across files (file order, then episode order),
            so that train / validation splits by episode never share an episode.
        files: (N,) int64 index into ``paths`` of each frame's file.
        metadata: the ``torchrl_explore`` metadata record of each file.

    Args:
        paths: one ``.mcap`` file or several; all must have the same frame size.
        topics: topic names to read.
        invalid_depth: the value of pixels with no reading, metres. The default is the env's far
            clamp (4.5 m): a Kinect reads nothing mostly beyond its range.

    Raises:
        DatasetError: a file cannot be read (see :func:`~torchrl_explore.datasets.read_recording`)
            or its frames differ in size from the first file's.
    """

    def __init__(self, paths: str | os.PathLike | Sequence[str | os.PathLike], topics: Topics = Topics(),
                 invalid_depth: float = 4.5):
        self.paths = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
        if not self.paths:
            raise DatasetError("TeleopDataset needs at least one file")
        frames, labels, episodes, files, self.metadata = [], [], [], [], []
        offset = 0
        for i, path in enumerate(self.paths):
            rec = read_recording(path, topics)
            if frames and rec.frames.shape[1:] != frames[0].shape[1:]:
                raise DatasetError(f"{path}: frames are {rec.frames.shape[2]}x{rec.frames.shape[1]}, but "
                                   f"{self.paths[0]} has {frames[0].shape[2]}x{frames[0].shape[1]}")
            frames.append(np.nan_to_num(rec.frames, nan=invalid_depth))
            labels.append(rec.labels)
            episodes.append(rec.episodes + offset)
            files.append(np.full(len(rec.labels), i, dtype=np.int64))
            self.metadata.append(rec.metadata)
            offset += int(rec.episodes.max()) + 1
        self.frames = torch.from_numpy(np.concatenate(frames))
        self.labels = torch.from_numpy(np.concatenate(labels))
        self.episodes = torch.from_numpy(np.concatenate(episodes))
        self.files = torch.from_numpy(np.concatenate(files))

    def __len__(self) -> int:
        return len(self.labels)

    def __getitem__(self, index):
        """``(frame (H, W) float32 metres, label int64)``."""
        return self.frames[index], self.labels[index]

    def label_counts(self) -> dict[str, int]:
        """Frames per label name (``left``, ``forward``, ``right``)."""
        counts = torch.bincount(self.labels, minlength=len(LABEL_NAMES))
        return {name: int(n) for name, n in zip(LABEL_NAMES, counts)}


__all__ = ["TeleopDataset"]
