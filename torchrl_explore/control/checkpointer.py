"""Save and restore every part of a training run together, so that a resumed run continues bit
for bit and a run killed at any moment, or a machine that lost power, loses at most the
iterations since its last checkpoint.

    RUN/checkpoints/latest           name of the newest durable checkpoint
    RUN/checkpoints/it_000300/       state.pt: every part's state dict, the loop's TrainState,
                                     the RNG states, the replay record, the running episodes
    RUN/replay/delta_*.pt            replay transitions, saved incrementally (replay_checkpoint.py)

A checkpoint is written in this order, each file synced to disk before the next step:
the new replay delta, ``it_N/state.pt``, then ``latest`` naming ``it_N``; only then are the
checkpoints older than the previous one deleted (with the deltas neither of the two needs). So
``latest`` never names a file that is not on disk, and if it names one that cannot be read (a
disk that lied about a sync) the previous generation is still there to resume from. A restore
deletes what a killed run left behind: checkpoint folders newer than the one it restores,
deltas no kept checkpoint needs, and unfinished temporary files.
"""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import torch

from ..fileio import atomic_path, crash_point, remove_temporaries, sync_folder, write_text
from . import run_folder
from .episodes import RunningEpisodes
from .replay_checkpoint import ReplayDeltas
from .state import TrainState


class CheckpointError(ValueError):
    """A run folder with no checkpoint to resume from, or none that can be read."""


class Checkpointer:
    """The run folder's checkpoints of ``parts`` (anything with ``state_dict``/``load_state_dict``),
    the replay ``buffer``, the loop's :class:`TrainState`, the RNGs and the running ``episodes``.

    Args:
        out: the run folder.
        parts: name -> stateful object (networks, loss, optimiser, schedule, exploration, evaluation).
        buffer: the replay buffer (saved incrementally).
        episodes: the in-process layouts' running episodes, or ``None`` (with workers or Ray the
            episodes start again).
    """

    def __init__(self, out: str | Path, *, parts: dict, buffer, episodes: RunningEpisodes | None = None):
        self.out = Path(out)
        self.root = self.out / "checkpoints"
        self.parts, self.buffer, self.episodes = parts, buffer, episodes
        self.episodes_restored = False
        """Whether :meth:`restore` found running episodes that this run's simulators continue."""
        self.deltas = ReplayDeltas(self.out / "replay")
        self._replay_records: dict[str, dict] = {}  # kept checkpoint -> its replay record
        self._torch_rng: torch.Tensor | None = None

    # -- saving --------------------------------------------------------------------------------
    def save(self, state: TrainState) -> Path:
        """Write a checkpoint of everything at ``state.iteration``; returns its folder."""
        folder = self.root / run_folder.checkpoint_name(state.iteration)
        previous = self.latest_name()
        replay = self.deltas.save(self.buffer, self._replay_records.get(previous))
        if folder.exists():  # left by a run killed before naming it
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        payload = {name: part.state_dict() for name, part in self.parts.items()}
        payload |= {
            "state": state.to_dict(),
            "replay": replay,
            "torch_rng": torch.get_rng_state(),
            "numpy_rng": _numpy_rng_state(),  # TorchRL's prioritised sampler draws from numpy's global RNG
            "episodes": self.episodes.state_dict() if self.episodes is not None else None,
        }
        with atomic_path(folder / "state.pt", crash_points=True) as tmp:
            torch.save(payload, tmp)
        sync_folder(self.root)
        with atomic_path(self.root / "latest", crash_points=True) as tmp:
            tmp.write_text(folder.name)
        self._replay_records[folder.name] = replay
        self._prune(keep=[folder.name] + ([previous] if previous and previous != folder.name else []))
        crash_point()
        return folder

    def _prune(self, keep: list[str]) -> None:
        """Delete every checkpoint but ``keep``, the deltas they do not need, temporary files."""
        for folder in self.root.glob("it_*"):
            if folder.name not in keep:
                shutil.rmtree(folder, ignore_errors=True)
        for name in keep:
            if name not in self._replay_records:
                payload = self._read(self.root / name / "state.pt")
                if payload is not None:
                    self._replay_records[name] = payload["replay"]
        self._replay_records = {name: self._replay_records[name] for name in keep if name in self._replay_records}
        self.deltas.prune(keep={d for record in self._replay_records.values() for d in record["deltas"]})
        remove_temporaries(self.root)
        sync_folder(self.root)

    # -- restoring -----------------------------------------------------------------------------
    def restore(self) -> TrainState:
        """Load the newest readable checkpoint into the parts, the buffer, the numpy RNG and the
        running episodes; clear what a killed run left behind; returns the loop's state. Call
        :meth:`attach` once the collector is built.

        Raises:
            CheckpointError: there is no checkpoint, or none that can be read with its replay.
        """
        name, payload = self._newest_readable()
        for part_name, part in self.parts.items():
            part.load_state_dict(payload[part_name])
        self.deltas.load(self.buffer, payload["replay"])
        _set_numpy_rng_state(payload["numpy_rng"])
        saved = payload.get("episodes")  # None: saved with workers or Ray
        if saved is None and payload.get("env") is not None:  # a version before the memory: the pybullet episode
            saved = {"backend": "pybullet", "simulator": payload["env"], "transform": None, "carrier": None,
                     "window": None}
        if self.episodes is not None and saved is not None:  # else the episodes start anew
            self.episodes_restored = self.episodes.load_state_dict(saved)
        self._replay_records = {name: payload["replay"]}
        self._torch_rng = payload["torch_rng"]
        state = TrainState.from_dict(payload["state"])
        run_folder.truncate_metrics(self.out, state.iteration)  # rows a killed run logged past it
        if self.latest_name() != name:
            write_text(self.root / "latest", name)
        self._prune(keep=[name] + self._older_than(name)[:1])
        return state

    def attach(self, collector) -> None:
        """Checkpoint ``collector``'s running episodes from now on, and after :meth:`restore` put
        back what building it reset: its next input, the env transforms' memory, the torch RNG
        (it draws while it sets up)."""
        if self.episodes is not None:
            self.episodes.attach(collector)
        if self._torch_rng is not None:
            torch.set_rng_state(self._torch_rng)
            self._torch_rng = None

    def latest(self) -> dict | None:
        """The newest readable checkpoint's payload (for reading, e.g. its test episodes), or None."""
        try:
            return self._newest_readable()[1]
        except CheckpointError:
            return None

    def _newest_readable(self) -> tuple[str, dict]:
        """``latest``'s checkpoint, or where it is unreadable the newest older one whose replay
        files are all there."""
        latest = self.latest_name()
        candidates = ([latest] if latest else []) + self._older_than(latest)
        if not candidates:
            raise CheckpointError(f"{self.out} has no checkpoint to resume from")
        problems = []
        for name in candidates:
            path = self.root / name / "state.pt"
            try:
                payload = _load(path)
            except Exception as e:  # noqa: BLE001 - any unreadable file: try the previous one
                problems.append(f"{path} cannot be read: {str(e).splitlines()[0][:200] if str(e) else type(e).__name__}")
                continue
            missing = self.deltas.missing(payload["replay"])
            if missing:
                problems.append(f"{path} needs {self.deltas.folder / missing[0]}, which is missing")
                continue
            if problems:
                warnings.warn(f"resuming from {name}: {'; '.join(problems)}", stacklevel=2)
            return name, payload
        raise CheckpointError("; ".join(problems))

    def latest_name(self) -> str | None:
        """The checkpoint ``latest`` names, if that folder exists."""
        path = self.root / "latest"
        try:
            name = path.read_text().strip()
        except (FileNotFoundError, UnicodeDecodeError):
            return None
        return name if name.startswith("it_") and (self.root / name).is_dir() else None

    def _older_than(self, name: str | None) -> list[str]:
        """Checkpoint folders older than ``name`` (all, for None), newest first."""
        folders = sorted((f.name for f in self.root.glob("it_*") if f.is_dir()), reverse=True)
        return [f for f in folders if name is None or f < name]

    @staticmethod
    def _read(path: Path) -> dict | None:
        try:
            return _load(path)
        except Exception:  # noqa: BLE001 - an unreadable checkpoint needs no deltas
            return None


def checkpoint_policy(checkpoint: str | Path, dst: str | Path, half: bool = True) -> Path:
    """Write the policy file of a run's checkpoint (``RUN/checkpoints/it_N``), control weights in
    half precision unless ``half`` is false: the weights of a run mid-way, which the run folder
    otherwise keeps only as its last and best policies.

    Raises:
        RunFolderError: not a checkpoint folder of a run folder, or its state is unreadable.
    """
    from .config import DQNConfig
    from .network import actor_for
    from .train_env import perception_net

    checkpoint = Path(checkpoint)
    out = checkpoint.parent.parent
    if checkpoint.parent.name != "checkpoints" or not (out / "config.json").is_file():
        raise run_folder.RunFolderError(f"{checkpoint} is not a checkpoint folder of a run (RUN/checkpoints/it_N)")
    state = Checkpointer._read(checkpoint / "state.pt")
    if state is None or "actor" not in state:
        raise run_folder.RunFolderError(f"{checkpoint / 'state.pt'} is missing or unreadable")
    saved = run_folder.read_config(out)
    config, perception = DQNConfig(**saved["dqn"]), saved["perception"]
    actor = actor_for(config, perception_net(perception) if config.finetune_perception else None)
    actor.load_state_dict(state["actor"])
    return run_folder.save_policy(out, actor, config, perception, run_folder.world_label(run_folder.read_worlds(out)),
                                  half=half, path=Path(dst))


def load_tests(out: str | Path) -> list[dict]:
    """The test episodes (with trajectories) kept in the run's newest checkpoint."""
    payload = Checkpointer(out, parts={}, buffer=None).latest()
    return payload["state"]["tests"] if payload is not None else []


def _load(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


def _numpy_rng_state() -> dict:
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
            "has_gauss": int(has_gauss), "cached": float(cached)}


def _set_numpy_rng_state(state: dict) -> None:
    np.random.set_state((state["name"], state["keys"].numpy().astype(np.uint32), state["pos"],
                         state["has_gauss"], state["cached"]))
