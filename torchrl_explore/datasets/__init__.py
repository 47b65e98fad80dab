"""Teleop datasets: MCAP files of ROS 2 messages (record, read, import), and a torch Dataset."""

from .bag_import import ImportConfig, import_bag
from .dataset import TeleopDataset
from .errors import DatasetError, TruncatedRecordingWarning
from .info import dataset_info, format_dataset_info
from .messages import LABEL_NAMES, Topics
from .reader import Recording, RecordingReader, Sample, read_recording
from .recorder import Recorder

__all__ = [
    "LABEL_NAMES", "DatasetError", "ImportConfig", "Recorder", "Recording", "RecordingReader", "Sample",
    "TeleopDataset", "Topics", "TruncatedRecordingWarning", "dataset_info", "format_dataset_info", "import_bag",
    "read_recording",
]
