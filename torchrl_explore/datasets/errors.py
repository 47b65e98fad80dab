"""The one error type of the dataset layer."""


class DatasetError(ValueError):
    """A dataset file cannot be used; the message names the file and the problem.

    Raised for a file that is not MCAP, a corrupt record, a missing topic, a wrong message type or
    depth encoding. A file that merely ends early (a killed recorder) is not an error: it reads
    back as its prefix with a :class:`TruncatedRecordingWarning`.
    """


class TruncatedRecordingWarning(UserWarning):
    """A recording has no footer (its recorder was killed) or ends mid-record; its prefix was read."""
