"""Type tests for values that arrive from JSON or the command line.

JSON's ``true`` and ``false`` are Python's ``True`` and ``False``, which are ints: ``isinstance(True,
int)`` holds, so a plain test would take ``--set envs=true`` for 1 robot. These refuse them.
"""

from __future__ import annotations

from typing import Any


def is_whole(value: Any) -> bool:
    """An int that is not a bool."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_number(value: Any) -> bool:
    """An int or float that is not a bool."""
    return is_whole(value) or isinstance(value, float)


__all__ = ["is_number", "is_whole"]
