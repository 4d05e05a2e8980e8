"""Point tracking on clips: ROI grid with row re-seeding, backends, diagnostics.

from gmvh_core.tracking import PRESETS, track_clip, diagnose, track_dataset
result = track_clip(clip, PRESETS["default"])        # TrackResult 2 x 155 x 49 x 12
quality = diagnose(result, truth_like(clip, result))  # synthetic clips: error vs truth

(a clip to encode with a trained run is tracked with the run's settings: docs/PYTHON.md)
"""

from gmvh_core.tracking.config import PRESETS, TrackConfig
from gmvh_core.tracking.core import track_clip, truth_like
from gmvh_core.tracking.dataset import track_dataset
from gmvh_core.tracking.quality import diagnose
from gmvh_core.tracking.result import TrackResult, tracks_path

__all__ = [
    "PRESETS",
    "TrackConfig",
    "TrackResult",
    "diagnose",
    "track_clip",
    "track_dataset",
    "tracks_path",
    "truth_like",
]
