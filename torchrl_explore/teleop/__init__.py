"""Teleoperators that label depth frames (a privileged expert, the keyboard) and the session that records them."""

from .expert import Expert, ExpertConfig
from .keyboard import KeyboardLabeller, KeyReader
from .session import LABELLERS, ExpertLabeller, run_teleop

__all__ = ["LABELLERS", "Expert", "ExpertConfig", "ExpertLabeller", "KeyReader", "KeyboardLabeller", "run_teleop"]
