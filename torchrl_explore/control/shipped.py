"""The policies shipped inside the package, by name.

They live in the package (``torchrl_explore/data/policies/``), not beside the checkout, so that an
installed wheel has them too: ``evaluate --policy circular_corridor`` works wherever the package is
installed. Seed 0 of each world is ``<world>.pt``, the other seeds ``seeds/<world>-s<N>.pt``;
policies trained only on the batched backend are ``batched/<world>-batched.pt`` (named apart, so
that ``<world>`` stays the pybullet-trained one).
"""

from __future__ import annotations

import os
from pathlib import Path

SHIPPED_POLICIES = Path(__file__).resolve().parents[1] / "data" / "policies"
"""The folder of the shipped policy files; the one place that knows it."""


def shipped_policy_names() -> list[str]:
    """Names of the shipped policies: ``circular_corridor``, ..., ``circular_corridor-s1``, ..."""
    return sorted(p.stem for p in SHIPPED_POLICIES.rglob("*.pt"))


def policy_path(name_or_path: str | os.PathLike) -> Path:
    """The policy file a user means: an existing file as it is, else the shipped policy of that name.

    Args:
        name_or_path: a policy file (``RUN/policy.pt``) or the name of a shipped one
            (``circular_corridor``, ``complex_world-s2``; see :func:`shipped_policy_names`).

    Raises:
        FileNotFoundError: neither a file nor a shipped name; the message lists the names.
    """
    path = Path(name_or_path)
    if path.exists():
        return path
    if path.name == str(name_or_path):  # a bare name: no folder, so it cannot be a path meant elsewhere
        shipped = [p for p in SHIPPED_POLICIES.rglob(f"{path.stem}.pt") if p.stem == path.stem]
        if shipped:
            return shipped[0]
    raise FileNotFoundError(f"policy file {name_or_path} does not exist, and it is not the name of a shipped "
                            f"policy ({', '.join(shipped_policy_names())})")


__all__ = ["SHIPPED_POLICIES", "policy_path", "shipped_policy_names"]
