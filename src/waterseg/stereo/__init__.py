"""The stereo pipeline's geometric half: RWPS (water plane) and NHLE (horizon, attitude). No torch."""

from waterseg.stereo.rwps import (
    RWPS,
    RWPS_PRESETS,
    RWPSConfig,
    RWPSResult,
    RWPSStatus,
    create_rwps_config,
    planes_agree,
)

__all__ = [
    "RWPS",
    "RWPS_PRESETS",
    "RWPSConfig",
    "RWPSResult",
    "RWPSStatus",
    "create_rwps_config",
    "planes_agree",
]
