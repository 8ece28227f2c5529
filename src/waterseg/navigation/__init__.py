"""What a boat's planner consumes, computed from a frame's labels and the geometry a pipeline has.

Owns: the water frame (:func:`water_frame`), obstacles measured from their own evidence (stereo points,
LiDAR points, or the water contact under a known camera height; :mod:`.measure`), free space by bearing
(:mod:`.free_space`), obstacle tracks across the frames of a sequence (:mod:`.tracking`), and the
:class:`Navigator` that a pipeline holds to do all three per frame (:mod:`.navigator`).

May import: numpy, scipy, OpenCV, and waterseg's ``types``, ``classes``, ``errors``, ``geometry`` and
``fusion.outputs``. Never the pipelines, the run, the sinks or ROS: they import it.

Layer: building blocks. It imports from its own layer and the ones below (core); never from above
(tests/test_architecture.py's LAYERS).
"""

from waterseg.navigation.config import NavigationConfig, TrackConfig
from waterseg.navigation.frames import water_frame, water_frame_transform
from waterseg.navigation.free_space import FreeSpace, free_space
from waterseg.navigation.measure import measure_obstacles
from waterseg.navigation.navigator import NavigationOutputs, Navigator
from waterseg.navigation.tracking import Track, Tracker

__all__ = [
    "FreeSpace",
    "NavigationConfig",
    "NavigationOutputs",
    "Navigator",
    "Track",
    "TrackConfig",
    "Tracker",
    "free_space",
    "measure_obstacles",
    "water_frame",
    "water_frame_transform",
]
