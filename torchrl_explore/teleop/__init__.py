"""Teleoperators that label depth frames: a privileged expert and the keyboard."""

from .expert import Expert, ExpertConfig

__all__ = ["Expert", "ExpertConfig"]
