"""Tracking a moving camera (:mod:`.tracking`): Algorithm 1 on a sequence of frames, each started
from the last estimate. ``python -m nerfloc_core.track`` tracks from the command line
(:mod:`nerfloc_core.cli.track`)."""

from nerfloc_core.track.tracking import (IMAGE_SUFFIXES, LOST_PCT, PATH_PTS, TRACK_STREAM, FrameResult, MotionModel,
                                         Sequence, TrackResult, as_particle, as_pose, folder_sequence, path_poses,
                                         path_sequence, track_sequence, view_sequence)

__all__ = ["IMAGE_SUFFIXES", "LOST_PCT", "PATH_PTS", "TRACK_STREAM", "FrameResult", "MotionModel", "Sequence",
           "TrackResult", "as_particle", "as_pose", "folder_sequence", "path_poses", "path_sequence",
           "track_sequence", "view_sequence"]
