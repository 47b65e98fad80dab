"""Teleop datasets: MCAP files of ROS 2 messages (record, read, import), and a torch Dataset."""

from .errors import DatasetError, TruncatedRecordingWarning
from .messages import LABEL_NAMES, Topics
from .reader import Recording, RecordingReader, Sample, read_recording
from .recorder import Recorder

__all__ = [
    "LABEL_NAMES", "DatasetError", "Recorder", "Recording", "RecordingReader", "Sample", "Topics",
    "TruncatedRecordingWarning", "read_recording",
]
