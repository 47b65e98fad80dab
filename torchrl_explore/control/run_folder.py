"""The run folder: config, metrics, resumable checkpoints and the policy file.

    RUN/config.json                  resolved DQN config, world name(s), seed, versions
    RUN/worlds.json                  the worlds trained on (each world's JSON, or "random")
    RUN/metrics/scalars/*/*.csv      TorchRL CSV logger output (step,value rows)
    RUN/checkpoints/, RUN/replay/    resumable checkpoints (checkpointer.py)
    RUN/policy.pt                    what ``torchrl-explore evaluate`` loads (the last weights)
    RUN/policy_best.pt               the weights of the best greedy test so far
    RUN/policies/it_N.pt             each checkpoint's weights (``keep_policies`` only)
    RUN/*.png                        plots (``torchrl-explore plot RUN``)
"""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path

import torch

from .. import __version__
from ..fileio import atomic_path, write_text
from ..perception.checkpoint import (
    SHIPPED_PERCEPTION, checkpoint_payload, load_failure_reason, model_from_checkpoint, read_checkpoint,
    without_subnormals,
)
from ..worlds import RANDOM_WORLDS
from ..worlds import parse_world
from ..transforms import check_history_steps, check_pool_kernel
from .config import DQNConfig
from .network import FEATURE_SHAPE, control_net, finetuned_perception, make_actor
from .shipped import policy_path
from .shield import ShieldConfig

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


def create(out: Path, config: DQNConfig, worlds: list, seed: int, perception, layout: dict | None = None,
           init_policy=None) -> None:
    """Start a run folder; refuses one that already holds a run (use resume instead). ``layout``:
    the simulators it started with (backend, workers, envs; a resume may use others);
    ``init_policy``: the policy file whose weights it starts from, if any."""
    if (out / "config.json").exists():
        raise RunFolderError(f"{out} already holds a run; pass --resume {out} to continue it, or another --out")
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "worlds.json", json.dumps([w if isinstance(w, str) else w.to_dict() for w in worlds], indent=1))
    meta = {
        "dqn": config.to_dict(),
        "world": world_label(worlds),
        "seed": seed,
        "perception": str(perception) if perception is not None else None,
        "layout": layout,
        "init_policy": str(init_policy) if init_policy is not None else None,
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


# -- the policy file ------------------------------------------------------------------------------
def checkpoint_name(iteration: int) -> str:
    """``it_N``, N padded to six digits so that a run's checkpoints sort by iteration."""
    return f"it_{iteration:06d}"


def kept_policy_path(out: Path, iteration: int) -> Path:
    """Where a run with ``keep_policies`` writes the policy of its checkpoint at ``iteration``,
    named as the checkpoint is."""
    return Path(out) / "policies" / f"{checkpoint_name(iteration)}.pt"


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
        "last_action": net.last_action,
        "mirror_symmetric": net.mirror_symmetric,
        "history": list(net.history),
        "state_pool": list(net.state_pool),
        "control": weights,
        "perception": (checkpoint_payload(tuned, {"finetuned_from": str(perception or SHIPPED_PERCEPTION)})
                       if tuned is not None else
                       _perception_checkpoint(perception)),
        "world": world,
        "dqn": config.to_dict(),
        "versions": _versions(),
    }
    path = path or out / "policy.pt"
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return path


def _perception_checkpoint(perception) -> dict:
    """The checkpoint dict of a run's perception CNN (``None``: the shipped weights)."""
    return read_checkpoint(perception if perception is not None else SHIPPED_PERCEPTION)


def load_policy(path: str | os.PathLike):
    """(perception Compose, greedy Q-value actor, metadata) of a policy file.

    Raises:
        RunFolderError: the file is missing, unreadable, not a policy, or its weights do not fit.
    """
    path = Path(path)
    return _policy_from_payload(read_policy_payload(path), path)


def _policy_from_payload(payload: dict, path: Path):
    from ..transforms import make_perception_transform

    actor = make_actor(**network_options(payload, path), ensemble=len(control_members(payload)))
    load_control_weights(actor, payload, path)
    perception = make_perception_transform(model_from_checkpoint(payload["perception"], path))
    meta = {k: payload[k] for k in ("world", "hidden", "dqn", "versions")}
    meta["shield"] = policy_shield(payload, path)
    return perception, actor.eval(), meta


def policy_shield(payload: dict, path: Path) -> ShieldConfig | None:
    """The :class:`~.shield.ShieldConfig` a policy file carries (``export-policy --shield``), or
    ``None`` (a run's own files: the network drives alone).

    Raises:
        RunFolderError: a shield this version cannot build, named.
    """
    shield = payload.get("shield")
    if shield is None:
        return None
    try:
        return ShieldConfig.from_dict(shield)
    except (TypeError, ValueError) as e:
        raise RunFolderError(f"{path}: its shield: {e}") from e


def network_options(payload: dict, path: Path) -> dict:
    """The control network's options a policy file records (``hidden``, ``last_action``,
    ``mirror_symmetric``, ``history``, ``state_pool``: :func:`~.network.make_actor`'s arguments).
    Files written before the last-action input (the symmetric network, the history, the pooled
    state) have no "last_action" ("mirror_symmetric", "history", "state_pool"): their networks do
    not read it (are not symmetric, read the full maps).

    Raises:
        RunFolderError: an option this version cannot build, named.
    """
    try:
        return {"hidden": tuple(payload["hidden"]), "last_action": bool(payload.get("last_action", False)),
                "mirror_symmetric": bool(payload.get("mirror_symmetric", False)),
                "history": check_history_steps(payload.get("history", ())),
                "state_pool": check_pool_kernel(payload.get("state_pool", ()), FEATURE_SHAPE[1:])}
    except (KeyError, TypeError, ValueError) as e:
        raise RunFolderError(f"{path}: {e}") from e


def control_members(payload: dict) -> list[dict]:
    """The control weights of a policy file, one dict per network: one, or an ensemble's several
    (``"control"`` a list; :func:`export_policy` of several files)."""
    control = payload["control"]
    return control if isinstance(control, list) else [control]


def load_control_weights(actor, payload: dict, path: Path) -> None:
    """Put a policy file's control weights (``payload``, read from ``path``) into ``actor``'s
    control network (an ensemble's into its members), in full precision.

    Raises:
        RunFolderError: the weights do not fit the network.
    """
    net = control_net(actor)
    members = control_members(payload)
    prefixes = [""] if len(members) == 1 else [f"members.{i}." for i in range(len(members))]
    weights = {prefix + k: v.float() for prefix, member in zip(prefixes, members) for k, v in member.items()}
    try:
        net.load_state_dict(without_subnormals(weights))
    except RuntimeError as e:
        raise RunFolderError(f"{path}: control weights do not fit hidden sizes {payload['hidden']}: "
                             f"{str(e).splitlines()[0][:200]}") from e


def read_init_policy(path: str | os.PathLike, config: DQNConfig, perception) -> tuple[Path, dict]:
    """(the file, its payload) of the policy a new run starts from (``--init-policy``), checked
    to fit the run: the same control network (``hidden``, ``last_action``, ``mirror_symmetric``,
    ``history``, ``state_pool`` of ``config``) on the same perception weights (``perception``;
    ``None``: the shipped ones). Features of another CNN would mean nothing to its weights, so a
    policy of another CNN (or one that fine-tuned its CNN) is refused rather than loaded.

    Raises:
        FileNotFoundError: neither a file nor the name of a shipped policy.
        RunFolderError: unreadable, not a policy, or a network or CNN other than the run's; the
            message names each difference.
    """
    path = policy_path(path)
    payload = read_policy_payload(path)
    if len(control_members(payload)) > 1:
        raise RunFolderError(f"--init-policy {path}: it is an ensemble of {len(control_members(payload))} networks; "
                             "a run trains one: start it from one of its members")
    found = network_options(payload, path)
    wanted = {name: getattr(config, name) for name in found}
    differ = [f"{name} {found[name]} (the run's: {wanted[name]})" for name in found if found[name] != wanted[name]]
    if differ:
        raise RunFolderError(f"--init-policy {path}: its control network differs from the run's: {'; '.join(differ)}")
    if not _same_weights(_perception_checkpoint(perception)["state_dict"], payload["perception"].get("state_dict", {})):
        raise RunFolderError(f"--init-policy {path}: it was trained on other perception weights than the run's "
                             f"({perception or SHIPPED_PERCEPTION}); pass the CNN it was trained on with --perception")
    return path, payload


def read_policy_payload(path: str | os.PathLike) -> dict:
    """The raw dict of a policy file (metadata such as ``world`` without building the networks);
    ``path`` may also name a shipped policy (:func:`~.shipped.policy_path`).

    Raises:
        FileNotFoundError: neither a file nor the name of a shipped policy.
        RunFolderError: the file is unreadable or not a policy.
    """
    path = policy_path(path)
    if not path.is_file():
        raise RunFolderError(f"policy file {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise RunFolderError(f"{path} is not a readable policy file: {load_failure_reason(e)}") from e
    if not isinstance(payload, dict) or payload.get("format") != POLICY_FORMAT:
        raise RunFolderError(f"{path} is not a torchrl_explore policy (no format={POLICY_FORMAT!r})")
    return payload


def _same_weights(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def export_policy(src: str | os.PathLike | list, dst: str | os.PathLike, half: bool = True,
                  shield: ShieldConfig | bool = True) -> Path:
    """Copy a policy file for shipping: checked to load, control weights in half precision
    (half the size; the greedy actions of the shipped policies are unchanged, see the README).

    ``src`` may be several files (or shipped names): the copy is then their ensemble, whose
    Q-values are the mean of all their networks' (:class:`~.network.QEnsemble`; an ensemble among
    them gives each of its networks). They must be the same control network on the same
    perception weights; the copy keeps the first one's config, trained-on world and shield.
    ``shield``: ``True`` keeps the first file's (a run's own files have none), ``False`` leaves it
    out, a :class:`~.shield.ShieldConfig` is the copy's (every greedy use of the file,
    ``evaluate`` and ``drive``, then runs its commands through it).

    Raises:
        RunFolderError: a file that does not load, or ensemble members that differ (named).
    """
    srcs = [Path(p) for p in (src if isinstance(src, list) else [src])]
    payloads = [read_policy_payload(p) for p in srcs]
    for p, payload in zip(srcs, payloads):
        _policy_from_payload(payload, p)  # refuse to ship a file that does not load
    payload = payloads[0]
    network = network_options(payload, srcs[0])
    for p, other in zip(srcs[1:], payloads[1:]):
        if network_options(other, p) != network:
            raise RunFolderError(f"cannot make one ensemble of {srcs[0]} and {p}: their control networks differ "
                                 f"({network} against {network_options(other, p)})")
        if not _same_weights(payload["perception"]["state_dict"], other["perception"]["state_dict"]):
            raise RunFolderError(f"cannot make one ensemble of {srcs[0]} and {p}: they read other perception weights")
    members = [m for other in payloads for m in control_members(other)]
    members = [{k: v.half() if half else v for k, v in m.items()} for m in members]
    payload["control"] = members[0] if len(members) == 1 else members
    payload["exported_from"] = str(srcs[0]) if len(srcs) == 1 else [str(p) for p in srcs]
    if shield is False:
        payload.pop("shield", None)
    elif shield is not True:
        payload["shield"] = shield.to_dict()
    with atomic_path(dst) as tmp:
        torch.save(payload, tmp)
    return Path(dst)
