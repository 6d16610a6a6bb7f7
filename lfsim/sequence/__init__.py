"""Sequences: keyframes or a tracker log over time, rendered frame by frame the way an
interactive session is (one working-set refinement per displayed frame, the loader reading in its
thread), with optional quincunx reconstruction (SPEC §5), per-frame stats and a video.

Pipeline order: after :mod:`lfsim.display_model` and :mod:`lfsim.observer`; see
:mod:`.spec` for the file format, :mod:`.runner` for what is measured.
"""

from .runner import FrameState, SequenceRun, frame_states, run_sequence
from .spec import CameraPose, ModelPose, SequenceSpec, load_sequence, parse_sequence
from .tracker import DeviceTrack, read_log
from .video import read_video, write_video

__all__ = ["CameraPose", "DeviceTrack", "FrameState", "ModelPose", "SequenceRun", "SequenceSpec",
           "frame_states", "load_sequence", "parse_sequence", "read_log", "read_video",
           "run_sequence", "write_video"]
