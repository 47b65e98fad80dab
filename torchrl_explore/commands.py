"""The three steering commands, defined once for the env, the datasets, perception and control.

The env's ``Discrete(3)`` actions, the teleop labels of ``/teleop/command``, the perception CNN's
classes and the Q-network's outputs are all these, in this order.
"""

LEFT, FORWARD, RIGHT = 0, 1, 2
COMMANDS = ("left", "forward", "right")
"""Command names by index: 0 turn left, 1 forward, 2 turn right."""
REST = 3
"""The "last command" of a robot that has not moved yet (just placed, or stopped): the batched
simulator's motion starts from it, and a control network that reads its last command sees it at
an episode's start."""
MIRRORED = (RIGHT, FORWARD, LEFT, REST)
"""Each command's mirror image, by index (left <-> right; forward and rest stay): what a
left-right mirrored corridor calls for, and what a mirrored frame's label or last command is."""
TURN_SIGN = {LEFT: 1.0, FORWARD: 0.0, RIGHT: -1.0}
"""Angular speed sign of each command (+ turns left, counter-clockwise seen from above)."""

__all__ = ["COMMANDS", "FORWARD", "LEFT", "MIRRORED", "REST", "RIGHT", "TURN_SIGN"]
