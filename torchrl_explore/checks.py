"""Tests for values that arrive from JSON or the command line: their types, and option names.

JSON's ``true`` and ``false`` are Python's ``True`` and ``False``, which are ints: ``isinstance(True,
int)`` holds, so a plain test would take ``--set envs=true`` for 1 robot. These refuse them.
"""

from __future__ import annotations

import dataclasses
from typing import Any


def is_whole(value: Any) -> bool:
    """An int that is not a bool."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_number(value: Any) -> bool:
    """An int or float that is not a bool."""
    return is_whole(value) or isinstance(value, float)


def refuse_unknown_options(options, config: type, what: str) -> None:
    """Raise ``ValueError`` naming every key of ``options`` that is not a field of the dataclass
    ``config``, and the fields there are: ``what`` says whose options they are (``"shield"``)."""
    known = {f.name for f in dataclasses.fields(config)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f"unknown {what} option(s) {unknown}; known: {sorted(known)}")


__all__ = ["is_number", "is_whole", "refuse_unknown_options"]
