"""Keyboard teleoperation in a terminal: one key press labels (and drives) one step.

Keys: ``a`` / left arrow turns left, ``w`` / up arrow goes forward, ``d`` / right arrow turns
right, ``q`` (or end of input) quits. The robot always moves forward at constant speed, so there
is no stop or reverse key; ``s`` / down and other keys are ignored. The env waits for each key,
so a person labels frames at their own pace, as in the paper's hand-labelled data set.

Keys come from any file descriptor: the terminal (put in cbreak mode, so keys arrive without
Enter while Ctrl-C still interrupts), a pipe or a pty, which is how the tests drive it headless.
The live view is a text status line on stderr with a coarse depth profile (the nearest reading
per column band, denser characters nearer), so it works over ssh and without a display.
"""

from __future__ import annotations

import os
import select
import sys
import termios
import tty
from typing import IO

import numpy as np

from ..commands import FORWARD, LEFT, RIGHT

#: Key (or escape sequence) -> command.
KEYMAP = {"a": LEFT, "A": LEFT, "\x1b[D": LEFT, "w": FORWARD, "W": FORWARD, "\x1b[A": FORWARD,
          "d": RIGHT, "D": RIGHT, "\x1b[C": RIGHT}
QUIT_KEYS = {"q", "Q", "\x03", "\x04"}  # q, Ctrl-C / Ctrl-D as raw bytes
HELP = "a/\u2190 left  w/\u2191 forward  d/\u2192 right  q quit"
#: Characters of the depth profile, far to near.
_SHADES = " .:-=+*#%@"
_NAMES = {LEFT: "left", FORWARD: "forward", RIGHT: "right"}


class KeyReader:
    """Reads single key presses from a file descriptor.

    Use it as a context manager: on a terminal it switches to cbreak mode and restores the
    previous settings on exit; pipes and files are read as they are.

    Args:
        source: a file object with ``fileno()`` or a raw file descriptor (default: stdin).
        escape_timeout: seconds to wait for the rest of an escape sequence after ESC.
    """

    def __init__(self, source: IO | int | None = None, escape_timeout: float = 0.05):
        source = sys.stdin if source is None else source
        self.fd = source if isinstance(source, int) else source.fileno()
        self.escape_timeout = escape_timeout
        self._saved = None

    def __enter__(self) -> "KeyReader":
        if os.isatty(self.fd):
            self._saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)
        return self

    def __exit__(self, *exc) -> None:
        if self._saved is not None:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            self._saved = None

    def read_key(self) -> str | None:
        """Block for the next key; arrow keys come back as their escape sequence. None at end of input."""
        first = os.read(self.fd, 1)
        if not first:
            return None
        key = first.decode("latin-1")
        if key == "\x1b":
            for _ in range(2):  # CSI arrows are ESC [ A..D
                ready, _, _ = select.select([self.fd], [], [], self.escape_timeout)
                if not ready:
                    break
                key += os.read(self.fd, 1).decode("latin-1")
        return key


def depth_profile(depth: np.ndarray, bands: int = 32, max_range: float = 4.5) -> str:
    """A one-line picture of a depth frame: the nearest reading per column band, denser = nearer."""
    depth = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=max_range)
    nearest = np.array([band.min() for band in np.array_split(depth, bands, axis=1)])
    level = np.clip((1.0 - nearest / max_range) * len(_SHADES), 0, len(_SHADES) - 1).astype(int)
    return "".join(_SHADES[i] for i in level)


class KeyboardLabeller:
    """Labels each step with the key a person presses, showing a status line first.

    Args:
        keys: where key presses come from (an entered :class:`KeyReader`).
        status: where the status line goes (default stderr); None shows nothing.
    """

    name = "keyboard"

    def __init__(self, keys: KeyReader, status: IO | None = sys.stderr):
        self.keys = keys
        self.status = status
        self.steps = 0
        self.last: int | None = None

    def act(self, obs: dict, info: dict) -> int | None:
        """Show the frame's status, wait for a command key; None when the person quits."""
        if self.status is not None:
            last = _NAMES.get(self.last, "-")
            self.status.write(f"\r\x1b[K step {self.steps:5d} | min {info['min_depth']:4.2f} m "
                              f"|{depth_profile(obs['depth'])}| last {last:7s} | {HELP}")
            self.status.flush()
        while (key := self.keys.read_key()) is not None and key not in QUIT_KEYS:
            if key in KEYMAP:
                self.steps += 1
                self.last = KEYMAP[key]
                return self.last
        if self.status is not None:
            self.status.write("\n")
        return None


__all__ = ["HELP", "KEYMAP", "KeyReader", "KeyboardLabeller", "QUIT_KEYS", "depth_profile"]
