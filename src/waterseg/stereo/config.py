"""The stereo pipeline's config: every parameter of FusedWSS (SGBM, RWPS, the proposer and its fusion, the
outputs, the planner outputs), its presets, and the preset a run takes by what is installed."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from waterseg.appearance import PROPOSERS, FastSAMConfig, GraphProposerConfig, LearnedProposerConfig
from waterseg.errors import ConfigError
from waterseg.fusion import FusionConfig
from waterseg.geometry.bev import BEVConfig
from waterseg.geometry.stereo import SGBMSettings
from waterseg.navigation import NavigationConfig
from waterseg.stereo.region_disparity import RegionDisparityConfig
from waterseg.stereo.rwps import RWPSConfig, create_rwps_config

__all__ = [
    "DEFAULT_PRESETS",
    "PIPELINE_PRESETS",
    "StereoPipelineConfig",
    "create_pipeline_config",
    "default_preset",
]


@dataclass(frozen=True)
class StereoPipelineConfig:
    """Every parameter of the stereo pipeline (recorded with results; YAML round trip)."""

    #: the stereo matcher: an SGBM preset (geometry.SGBM_PRESETS) sized to the image width, any of its
    #: parameters set on top (``sgbm: fast`` in YAML is the preset alone)
    sgbm: SGBMSettings = field(default_factory=SGBMSettings)
    rwps: RWPSConfig = field(default_factory=RWPSConfig)
    #: a registered proposer (waterseg.appearance.PROPOSERS) or "none"; its config is the field of the
    #: same name below
    proposer: str = "graph"
    graph: GraphProposerConfig = field(default_factory=GraphProposerConfig)
    fastsam: FastSAMConfig = field(default_factory=FastSAMConfig)
    learned: LearnedProposerConfig = field(default_factory=LearnedProposerConfig)
    crop_margin_px: float = 50.0  # proposals cover the image below the horizon minus this (FusedWSS: 50)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    bev: BEVConfig | None = field(default_factory=BEVConfig)
    variants: bool = True  # also return the RWPS-alone and point-prompt water masks
    # without a confirmed plane, segments whose stereo points lie this far below the kept plane (m) are
    # reflections, i.e. water; 0 disables the cue
    mirror_depth: float = 0.3
    #: with the learned appearance network (the agree rule): where the plane is lost and no IMU is given,
    #: the network's water-sky boundary gives the fallback plane its roll and pitch (RWPS's horizon_hint);
    #: the network then runs before RWPS, with the last frame's horizon as its prior
    appearance_horizon: bool = False
    #: a JSON file of the camera mounting (height, roll, pitch) learned before: where RWPS's estimate
    #: starts when the file exists; :meth:`StereoWaterSegmenter.close` writes the estimate back to it
    mounting_file: str | None = None
    output_frame: Literal["input", "rectified"] = (
        "input"  # raw input pairs: masks mapped back to the raw image
    )
    #: the proposer runs on the worker thread beside SGBM (after the appearance network, when it runs
    #: there), its crop at the last frame's horizon instead of this frame's: the step is shorter by the
    #: proposals' time where a core is free (fused: 2.77x SGBM -> 2.25x; waterseg: 2.42x -> 1.77x), the
    #: segments those of a crop a few rows different (nine simulator presets: every one within 0.0005
    #: mIoU of the late proposals; docs/benchmarks.md). False: after RWPS, cropped at this frame's horizon
    early_proposals: bool = True
    #: a run hands the step the next frame: its pair is rectified and matched on a thread of its own as
    #: soon as this frame's disparity is there, beside this frame's plane, fusion and outputs (the same
    #: results; without a network the step 1.93x -> 1.45x SGBM as a run steps it, docs/benchmarks.md)
    match_ahead: bool = True
    #: the planner outputs: obstacles measured from their disparity, free space by bearing, tracks
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    #: the planner outputs' ranges: each obstacle's disparity refined as a whole against the right image
    #: (SGBM's locks to whole pixels on a hull); stereo.region_disparity
    refine_ranges: RegionDisparityConfig = field(default_factory=RegionDisparityConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.sgbm, SGBMSettings):  # a preset's name, as configs before wrote it
            object.__setattr__(self, "sgbm", SGBMSettings.from_value(self.sgbm))
        if self.proposer != "none" and (self.proposer not in PROPOSERS or not hasattr(self, self.proposer)):
            raise ConfigError(f"unknown proposer {self.proposer!r} ({', '.join((*PROPOSERS, 'none'))})")


#: "waterseg": offline graph proposer + coverage rule + the waterseg RWPS preset (the default);
#: "fusedwss-paper": the paper's FastSAM + IoU 0.1 + paper RWPS (needs fastsam.weights);
#: "fast": the fast SGBM preset and a smaller proposer resolution for small computers.
PIPELINE_PRESETS: dict[str, StereoPipelineConfig] = {
    "waterseg": StereoPipelineConfig(),
    "fusedwss-paper": StereoPipelineConfig(
        rwps=create_rwps_config("fusedwss-paper"),
        proposer="fastsam",
        fusion=FusionConfig(rule="iou", iou_threshold=0.1),
        early_proposals=False,  # the paper's order: FastSAM on the crop at this frame's horizon
    ),
    # the graph proposer's segments judged by the plane and by the learned appearance network (nn extra)
    # (rwps.appearance_gate=0.5 also gates RANSAC by the network's water: measured on the nine presets it
    # lowers the night horizon RMSD from 3.19 to 3.03 px but raises five others by 0.01-0.02 px, so it
    # stays an option, off here). learned.use_prior stays on: without the prior the simulator's fog and rain
    # gain 0.005 / 0.002, but a calm stretch after texture loses its horizon (7.1 px on one sequence of
    # four, 3.4 with the prior) and real photos gain from a right prior; docs/benchmarks.md
    "fused": StereoPipelineConfig(
        fusion=FusionConfig(rule="agree", appearance_pixels=True), appearance_horizon=True
    ),
    "fast": StereoPipelineConfig(
        sgbm=SGBMSettings("fast"),
        rwps=dataclasses.replace(RWPSConfig(), stride=3),
        graph=GraphProposerConfig(max_width=192),
    ),
}


#: the preset `waterseg run stereo` (and the ROS 2 node) runs without --preset / --config, per install:
#: the core install (no torch) keeps the graph proposer + coverage rule; with the nn extra the `fused`
#: preset, measured at least as good on every simulator preset (docs/benchmarks.md)
DEFAULT_PRESETS = {"core": "waterseg", "nn": "fused"}


def default_preset() -> tuple[str, str]:
    """(preset, why): the stereo preset used when none is named, by what is installed (found without
    importing torch)."""
    import importlib.util

    from waterseg._shipped import SHIPPED_APPEARANCE_WEIGHTS, shipped_appearance_int8, shipped_path

    nn = all(
        importlib.util.find_spec(m) is not None for m in ("torch", "segmentation_models_pytorch", "timm")
    )
    if nn and shipped_path(SHIPPED_APPEARANCE_WEIGHTS).is_file():
        return DEFAULT_PRESETS["nn"], (
            "the nn extra is installed: the graph proposer's segments judged by the plane and by the learned "
            "appearance network"
        )
    from waterseg.onnxrt import installed

    if installed("openvino") and shipped_appearance_int8() is not None:
        return DEFAULT_PRESETS["nn"], (
            "the openvino extra is installed: the graph proposer's segments judged by the plane and by the "
            "learned appearance network (its INT8 graph on OpenVINO)"
        )
    why = "no torch" if not nn else "no shipped appearance weights"
    return DEFAULT_PRESETS["core"], f"core install ({why}): graph proposer + coverage rule"


def create_pipeline_config(name: str = "waterseg", **overrides: Any) -> StereoPipelineConfig:
    """A preset with top-level overrides; nested ones by ``rwps={"nominal_height": 1.2}`` style dicts."""
    try:
        base = PIPELINE_PRESETS[name]
    except KeyError:
        raise ConfigError(
            f"unknown pipeline preset {name!r}; choose one of {', '.join(PIPELINE_PRESETS)}"
        ) from None
    changes: dict[str, Any] = {}
    for key, value in overrides.items():
        if not hasattr(base, key):
            raise ConfigError(f"pipeline config has no field {key!r}")
        current = getattr(base, key)
        if isinstance(value, dict) and dataclasses.is_dataclass(current):
            try:
                value = dataclasses.replace(current, **value)  # type: ignore[type-var]
            except TypeError as exc:
                raise ConfigError(f"pipeline config {key}: {exc}") from None
        changes[key] = value
    return dataclasses.replace(base, **changes)
