"""Trial recordings: MCAP files with Foxglove schemas (`TrialRecorder`), read back with `read_recording`.

See docs/recording.md for the topics and how to open a recording in Foxglove.
"""

from rvc_bt.recording.reader import Recording, read_recording
from rvc_bt.recording.writer import TrialRecorder

__all__ = ["Recording", "TrialRecorder", "read_recording"]
