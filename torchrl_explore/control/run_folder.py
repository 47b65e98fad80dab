"""The run folder: config, metrics, resumable checkpoints and the policy file.

    RUN/config.json                  resolved DQN config, world name(s), seed, versions
    RUN/worlds.json                  the worlds trained on (each world's JSON, or "random")
    RUN/metrics/scalars/*/*.csv      TorchRL CSV logger output (step,value rows)
    RUN/checkpoints/latest           name of the newest complete checkpoint
    RUN/checkpoints/it_000300/       state.pt (nets, optimiser, schedule, RNG, env, replay record)
    RUN/replay/delta_*.pt            replay transitions, saved incrementally (replay_checkpoint.py)
    RUN/policy.pt                    what ``torchrl-explore evaluate`` loads (the last weights)
    RUN/policy_best.pt               the weights of the best greedy test so far
    RUN/*.png                        plots (``torchrl-explore plot RUN``)

Checkpoints are written into a fresh folder and only then named in ``latest`` (atomically), so a
run killed mid-checkpoint resumes from the previous one.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
from pathlib import Path

import numpy as np
import torch

from .. import __version__
from ..fileio import atomic_path, write_text
from ..perception.checkpoint import SHIPPED_PERCEPTION, checkpoint_payload, model_from_checkpoint, read_checkpoint
from ..envs.corridor_env import RANDOM_WORLDS
from ..worlds import parse_world
from .config import DQNConfig
from .network import ControlNet, control_net, finetuned_perception, make_actor
from .replay_checkpoint import ReplayDeltas

POLICY_FORMAT = "torchrl_explore.policy"
POLICY_VERSION = 1


class RunFolderError(ValueError):
    """A run folder or policy file that cannot be used; the message names the path and why."""


def world_label(specs: list) -> str:
    """A short name for a run's worlds, e.g. "circular_corridor" or "straight_corridor+random"."""
    return "+".join(w if isinstance(w, str) else w.name for w in specs)


def env_world(specs: list):
    """What :class:`~torchrl_explore.envs.CorridorEnv` takes for these worlds."""
    return specs[0] if len(specs) == 1 else specs


def read_worlds(out: Path) -> list:
    """The run's worlds, from ``worlds.json`` (each a world's JSON, or "random")."""
    items = json.loads((out / "worlds.json").read_text())
    return [w if w == RANDOM_WORLDS else parse_world(w, source=str(out / "worlds.json")) for w in items]


def create(out: Path, config: DQNConfig, worlds: list, seed: int, perception) -> None:
    """Start a run folder; refuses one that already holds a run (use resume instead)."""
    if (out / "config.json").exists():
        raise RunFolderError(f"{out} already holds a run; pass --resume {out} to continue it, or another --out")
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "worlds.json", json.dumps([w if isinstance(w, str) else w.to_dict() for w in worlds], indent=1))
    meta = {
        "dqn": config.to_dict(),
        "world": world_label(worlds),
        "seed": seed,
        "perception": str(perception) if perception is not None else None,
        "versions": _versions(),
    }
    write_text(out / "config.json", json.dumps(meta, indent=2))


def read_config(out: Path) -> dict:
    path = out / "config.json"
    if not path.exists():
        raise RunFolderError(f"{out} is not a run folder (no config.json)")
    meta = json.loads(path.read_text())
    meta["dqn"]["hidden"] = tuple(meta["dqn"]["hidden"])
    return meta


def _versions() -> dict:
    import tensordict
    import torchrl

    return {"torchrl_explore": __version__, "torch": str(torch.__version__), "torchrl": torchrl.__version__,
            "tensordict": tensordict.__version__, "python": platform.python_version()}


# -- checkpoints ----------------------------------------------------------------------------------
def save_checkpoint(out: Path, state: dict, eval_states: torch.Tensor, *, actor, loss_module, optimizer, scheduler,
                    greedy, buffer, env) -> Path:
    """Write everything needed to continue bit for bit; returns the checkpoint folder.

    ``state`` is the training loop's own state; its ``"replay_saved"`` entry (the buffer's write
    count at the previous checkpoint) is updated here.
    """
    root = out / "checkpoints"
    folder = root / f"it_{state['iteration']:06d}"
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    deltas = ReplayDeltas(out / "replay")
    replay = deltas.save(buffer, since=state.get("replay_saved", 0))
    state["replay_saved"] = replay["write_count"]
    env_state = None  # env=None: the episodes run in worker processes and start again on resume
    if env is not None:
        env_state = env.get_state()
        env_state["physics"] = torch.frombuffer(bytearray(env_state["physics"]), dtype=torch.uint8)
    payload = {
        "state": state,
        "eval_states": eval_states,
        "replay": replay,
        "actor": actor.state_dict(),
        "loss": loss_module.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "greedy": greedy.state_dict(),
        "torch_rng": torch.get_rng_state(),
        "numpy_rng": _numpy_rng_state(),  # TorchRL's prioritised sampler draws from numpy's global RNG
        "env": env_state,
    }
    with atomic_path(folder / "state.pt") as tmp:
        torch.save(payload, tmp)
    write_text(root / "latest", folder.name)
    for old in root.glob("it_*"):
        if old.name != folder.name:
            shutil.rmtree(old, ignore_errors=True)
    deltas.prune(keep=replay["deltas"])
    return folder


def load_checkpoint(out: Path, *, actor, loss_module, optimizer, scheduler, greedy, buffer, env) -> dict:
    """Restore the newest checkpoint into the given objects; returns the loop's state dict.

    The env's running episode is restored on its next reset (the collector's first). The torch
    RNG state comes back under ``"torch_rng"``: set it once the collector is built, so that the
    collector continues with the draws it would have made.
    """
    payload = _read_latest(out)
    if payload is None:
        raise RunFolderError(f"{out} has no checkpoint to resume from")
    actor.load_state_dict(payload["actor"])
    loss_module.load_state_dict(payload["loss"])
    optimizer.load_state_dict(payload["optimizer"])
    scheduler.load_state_dict(payload["scheduler"])
    greedy.load_state_dict(payload["greedy"])
    ReplayDeltas(out / "replay").load(buffer, payload["replay"])
    _set_numpy_rng_state(payload["numpy_rng"])
    env_state = payload["env"]
    if env is not None and env_state is not None:  # None on either side: the episode starts anew
        env_state["physics"] = env_state["physics"].numpy().tobytes()
        env.restore_on_next_reset(env_state)
    return payload["state"] | {"torch_rng": payload["torch_rng"], "eval_states": payload["eval_states"]}


def _read_latest(out: Path) -> dict | None:
    """The newest complete checkpoint's ``state.pt`` (weights-only), or None if there is none."""
    latest = out / "checkpoints" / "latest"
    if not latest.exists():
        return None
    path = out / "checkpoints" / latest.read_text().strip() / "state.pt"
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise RunFolderError(f"{path} cannot be read: {str(e).splitlines()[0][:200]}") from e


def _numpy_rng_state() -> dict:
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
            "has_gauss": int(has_gauss), "cached": float(cached)}


def _set_numpy_rng_state(state: dict) -> None:
    np.random.set_state((state["name"], state["keys"].numpy().astype(np.uint32), state["pos"],
                         state["has_gauss"], state["cached"]))


def truncate_metrics(out: Path, iteration: int) -> None:
    """Drop metric rows logged after ``iteration`` (a killed run logged past its last checkpoint)."""
    for csv in (out / "metrics" / "scalars").rglob("*.csv"):
        rows = csv.read_text().splitlines()
        kept = [r for r in rows if r and int(float(r.split(",")[0])) <= iteration]
        if len(kept) != len(rows):
            write_text(csv, "".join(f"{r}\n" for r in kept))


def read_metrics(out: Path) -> dict[str, tuple[list[int], list[float]]]:
    """Every logged metric as (steps, values), keyed by name (e.g. "train/loss")."""
    root = out / "metrics" / "scalars"
    metrics = {}
    for csv in sorted(root.rglob("*.csv")):
        steps, values = [], []
        for row in csv.read_text().splitlines():
            if row:
                s, v = row.split(",")
                steps.append(int(float(s)))
                values.append(float(v))
        metrics[csv.relative_to(root).with_suffix("").as_posix()] = (steps, values)
    return metrics


def load_tests(out: Path) -> list[dict]:
    """The test episodes (with trajectories) kept in the newest checkpoint."""
    payload = _read_latest(out)
    return payload["state"]["tests"] if payload is not None else []


# -- the policy file ------------------------------------------------------------------------------
def save_policy(out: Path, actor, config: DQNConfig, perception, world: str, half: bool = False,
                path: Path | None = None) -> Path:
    """Write a self-contained policy: control weights, their config, the perception checkpoint.

    A fine-tuned actor's CNN is embedded in place of the checkpoint it started from, so the file
    loads the same way whether the CNN was frozen or not.
    """
    net = control_net(actor)
    tuned = finetuned_perception(actor)
    weights = {k: (v.half() if half else v).detach().cpu() for k, v in net.state_dict().items()}
    payload = {
        "format": POLICY_FORMAT,
        "version": POLICY_VERSION,
        "hidden": list(net.hidden),
        "control": weights,
        "perception": (checkpoint_payload(tuned, {"finetuned_from": str(perception or SHIPPED_PERCEPTION)})
                       if tuned is not None else
                       read_checkpoint(perception if perception is not None else SHIPPED_PERCEPTION)),
        "world": world,
        "dqn": config.to_dict(),
        "versions": _versions(),
    }
    path = path or out / "policy.pt"
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return path


def load_policy(path: str | os.PathLike):
    """(perception Compose, greedy Q-value actor, metadata) of a policy file.

    Raises:
        RunFolderError: the file is missing, unreadable, not a policy, or its weights do not fit.
    """
    path = Path(path)
    return _policy_from_payload(read_policy_payload(path), path)


def _policy_from_payload(payload: dict, path: Path):
    from ..transforms import make_perception_transform

    actor = make_actor(tuple(payload["hidden"]))
    net: ControlNet = control_net(actor)
    try:
        net.load_state_dict({k: v.float() for k, v in payload["control"].items()})
    except RuntimeError as e:
        raise RunFolderError(f"{path}: control weights do not fit hidden sizes {payload['hidden']}: "
                             f"{str(e).splitlines()[0][:200]}") from e
    perception = make_perception_transform(model_from_checkpoint(payload["perception"], path))
    meta = {k: payload[k] for k in ("world", "hidden", "dqn", "versions")}
    return perception, actor.eval(), meta


def read_policy_payload(path: str | os.PathLike) -> dict:
    """The raw dict of a policy file (metadata such as ``world`` without building the networks).

    Raises:
        RunFolderError: the file is missing, unreadable or not a policy.
    """
    path = Path(path)
    if not path.is_file():
        raise RunFolderError(f"policy file {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise RunFolderError(f"{path} is not a readable policy file: {str(e).splitlines()[0][:200]}") from e
    if not isinstance(payload, dict) or payload.get("format") != POLICY_FORMAT:
        raise RunFolderError(f"{path} is not a torchrl_explore policy (no format={POLICY_FORMAT!r})")
    return payload


def export_policy(src: str | os.PathLike, dst: str | os.PathLike, half: bool = True) -> Path:
    """Copy a policy file for shipping: checked to load, control weights in half precision
    (half the size; the greedy actions of the shipped policies are unchanged, see the README)."""
    src, dst = Path(src), Path(dst)
    payload = read_policy_payload(src)
    _policy_from_payload(payload, src)  # refuse to ship a file that does not load
    if half:
        payload["control"] = {k: v.half() for k, v in payload["control"].items()}
    payload["exported_from"] = str(src)
    with atomic_path(dst) as tmp:
        torch.save(payload, tmp)
    return dst
