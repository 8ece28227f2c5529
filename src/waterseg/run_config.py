"""What a run is, besides the pipeline's config: :class:`RunOptions`, and the ``config.yaml`` every run
writes, which holds both.

``config.yaml`` of a run::

    waterseg_run: 1          # the file's format
    pipeline: stereo         # the registered pipeline (waterseg.pipelines.PIPELINES)
    run: {input: ..., layout: auto, calib: null, topics: {}, mask_format: ids, ...}   # RunOptions
    config: {...}            # the pipeline's config dataclass

``waterseg run --config OUT/config.yaml --out NEW`` repeats the run exactly (any flag given beside it
overrides the file); ``waterseg run <name> --config OUT/config.yaml`` takes its pipeline config only. A
plain pipeline config YAML (the format before) is still read by ``--config``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, TypeVar

from waterseg.config import dump_yaml, from_dict, to_dict
from waterseg.errors import ConfigError

__all__ = [
    "RUN_FILE_FORMAT",
    "RUN_TIME_OPTIONS",
    "RunFile",
    "RunFlag",
    "RunOptions",
    "read_run_file",
    "run_file_text",
    "run_flags",
]

RUN_FILE_FORMAT = 1
T = TypeVar("T")


@dataclass(frozen=True)
class RunFlag:
    """How a :class:`RunOptions` field is set from ``waterseg run <pipeline>``'s command line (the flags are
    generated from these): ``kind`` str, int, float, path (a file; stored as its string) or switch (a flag
    without a value that sets ``value``, and the fields of ``also``); ``choices``: the name of the list of
    allowed values (``mask_formats``, ``video_formats``), named in the help; ``shown_by``: the
    :attr:`~waterseg.pipelines.PipelineSpec.run_flags` entry a command must have to show it; ``minimum``:
    the smallest value."""

    flag: str
    help: str
    kind: str = "str"
    value: object = True
    also: tuple[tuple[str, object], ...] = ()
    choices: str | None = None
    shown_by: str | None = None
    minimum: float | None = None

    @property
    def dest(self) -> str:
        """The Python name of the flag (``--no-overlays`` -> ``no_overlays``)."""
        return self.flag[2:].replace("-", "_")

    def choice_values(self) -> tuple[str, ...]:
        """The allowed values (empty: any)."""
        if self.choices == "mask_formats":
            from waterseg.data.predictions import MASK_FORMATS

            return tuple(MASK_FORMATS)
        if self.choices == "video_formats":
            from waterseg.viz.video import VIDEO_FORMATS

            return tuple(VIDEO_FORMATS)
        return ()


def _flag(flag: str, help: str, **kw: Any) -> dict[str, RunFlag]:
    """A field's metadata naming its command-line flag."""
    if "also" in kw:
        kw["also"] = tuple(kw["also"].items())
    return {"flag": RunFlag(flag, help, **kw)}


@dataclass(frozen=True)
class RunOptions:
    """Everything about a run that is not the pipeline's config: where its frames come from and what it
    writes. Saved in the run's ``config.yaml``.

    - ``input``: the input path; ``layout``: its source (``auto``: detected); ``calib``: a calibration
      file overriding the input's own; ``topics``: bag topics by role; ``imu``: a folder of IMU horizon
      masks by image stem (single camera);
    - ``mask_format``: ids, mods, lars or kitti-road; ``method``: the MODS method name; ``mask_dir``: a
      folder under the output for the masks;
    - ``overlays``, ``bev``, ``water_prob``, ``variants``: which per-frame outputs are written; ``video``:
      mp4, gif or none;
    - ``out_bag``: also write a ROS bag of the outputs; ``rerun``: also write a rerun recording;
    - ``warmup``: how ``--resume`` rebuilds the temporal state. None (the default): exactly, so that a
      resumed run writes the same bytes as one never stopped: from the pipeline's last saved state
      (``state_every``: saved every that many frames, ``state/<sequence>.npz``; a pipeline that cannot
      save its state is replayed from the start of the sequence). A number: only that many frames before
      the first new one are replayed (faster on a long sequence, and the first frames after it may
      differ slightly, in the water probability's last digit); ``max_frames``: stop after this many;
    - per invocation, never saved in ``config.yaml`` (:data:`RUN_TIME_OPTIONS`: a repeated run is not
      resumed because the first one was): ``resume``: continue the run in the output folder; ``overwrite``:
      replace the run there (removing only its own files); ``lock_wait``: seconds to wait for another run
      still writing the folder (0: an error at once).
    """

    input: str = ""
    layout: str = "auto"
    calib: str | None = None
    topics: dict[str, str] = field(default_factory=dict)
    imu: str | None = None
    mask_format: str = field(
        default="ids",
        metadata=_flag(
            "--mask-format",
            "ids: what waterseg eval reads; kitti: road probabilities",
            choices="mask_formats",
        ),
    )
    method: str = "waterseg"
    mask_dir: str = ""
    overlays: bool = field(
        default=True,
        metadata=_flag(
            "--no-overlays",
            "Skip overlay pictures (and the video)",
            kind="switch",
            value=False,
            also={"video": "none"},
        ),
    )
    bev: bool = field(
        default=True,
        metadata=_flag("--no-bev", "Skip bird's-eye views", kind="switch", value=False, shown_by="bev"),
    )
    water_prob: bool = False
    variants: bool = field(
        default=False,
        metadata=_flag(
            "--variants",
            "Also write the RWPS-alone and point-prompt masks",
            kind="switch",
            shown_by="variants",
        ),
    )
    video: str = field(
        default="mp4", metadata=_flag("--video", "The overlays as a video", choices="video_formats")
    )
    out_bag: str | None = field(
        default=None,
        metadata=_flag(
            "--out-bag",
            "Also write the results as a ROS 2 bag: FILE.mcap (one MCAP file) or a folder name (a ROS 2 bag "
            "folder); topics under /waterseg (ros extra)",
            kind="path",
        ),
    )
    rerun: str | None = field(
        default=None,
        metadata=_flag(
            "--rerun",
            "Also write a rerun recording FILE.rrd (rerun extra; open with `rerun FILE.rrd`)",
            kind="path",
        ),
    )
    warmup: int | None = None
    state_every: int = 100
    max_frames: int | None = field(
        default=None, metadata=_flag("--max-frames", "Stop after this many frames", kind="int", minimum=1)
    )
    resume: bool = field(
        default=False,
        metadata={
            "saved": False,
            **_flag("--resume", "Continue an interrupted run in the same --out", kind="switch"),
        },
    )
    overwrite: bool = field(
        default=False,
        metadata={
            "saved": False,
            **_flag(
                "--overwrite", "Replace an earlier run in --out (removes only its own files)", kind="switch"
            ),
        },
    )
    lock_wait: float = field(
        default=0.0,
        metadata={
            "saved": False,
            **_flag(
                "--lock-wait",
                "Seconds to wait for another run still writing --out (default: an error at once)",
                kind="float",
                minimum=0.0,
            ),
        },
    )

    def __post_init__(self) -> None:
        from waterseg.data.predictions import MASK_FORMATS
        from waterseg.viz.video import VIDEO_FORMATS

        if self.video not in VIDEO_FORMATS:
            raise ConfigError(f"unknown video format {self.video!r} ({', '.join(VIDEO_FORMATS)})")
        if self.mask_format not in MASK_FORMATS:
            raise ConfigError(f"unknown mask format {self.mask_format!r} ({', '.join(MASK_FORMATS)})")
        for name in ("mask_dir", "method"):
            _plain_relative(name, getattr(self, name), allow_empty=name == "mask_dir")
        if self.warmup is not None and self.warmup < 0:
            raise ConfigError(f"warmup must be >= 0 (or null: exact), got {self.warmup}")
        if self.state_every < 1:
            raise ConfigError(f"state_every must be >= 1, got {self.state_every}")
        if self.max_frames is not None and self.max_frames < 0:
            raise ConfigError(f"max_frames must be >= 0, got {self.max_frames}")
        if not self.lock_wait >= 0:  # NaN too
            raise ConfigError(f"lock_wait must be >= 0 seconds, got {self.lock_wait}")
        if self.resume and self.overwrite:
            raise ConfigError(
                "--resume continues the run in the output folder and --overwrite replaces it; give one"
            )

    def saved(self) -> dict[str, Any]:
        """The options as ``config.yaml`` holds them (without the per-invocation ones)."""
        return {k: v for k, v in to_dict(self).items() if k not in RUN_TIME_OPTIONS}

    def with_(self, **changes: Any) -> RunOptions:
        """A copy with ``changes`` (None values are left as they are)."""
        known = {f.name for f in fields(self)}
        unknown = set(changes) - known
        if unknown:
            raise ConfigError(f"unknown run options {sorted(unknown)} (known: {', '.join(sorted(known))})")
        return replace(self, **{k: v for k, v in changes.items() if v is not None})


#: the RunOptions of one invocation, never saved in (nor read from) a run's config.yaml
RUN_TIME_OPTIONS = frozenset(f.name for f in fields(RunOptions) if not f.metadata.get("saved", True))


def run_flags() -> list[tuple[str, RunFlag]]:
    """(field, flag) of every :class:`RunOptions` field that ``waterseg run`` sets from a flag, in field
    order: the command's output and run flags are generated from these."""
    return [(f.name, f.metadata["flag"]) for f in fields(RunOptions) if "flag" in f.metadata]


def _plain_relative(name: str, value: str, allow_empty: bool) -> None:
    """``value`` names a folder inside the output: relative, no ``..``, no empty part (a ConfigError)."""
    import re

    if not value and allow_empty:
        return
    parts = value.replace("\\", "/").split("/")
    if (
        not value
        or value.startswith(("/", "~"))
        or re.match(r"^[A-Za-z]:", value)
        or any(p in ("", ".", "..") for p in parts)
        or "\0" in value
    ):
        raise ConfigError(
            f"{name} must be a folder name inside the output folder (relative, no '..'), got {value!r}"
        )


@dataclass(frozen=True)
class RunFile:
    """A run's ``config.yaml``, read: the pipeline's name, its run options and its config (plain data
    until :meth:`config_as` checks it against the pipeline's config class)."""

    pipeline: str
    options: RunOptions
    config: dict[str, Any]
    path: Path

    def config_as(self, cls: type[T]) -> T:
        return from_dict(cls, self.config, f"{self.path}: config")


def run_file_text(pipeline: str, options: RunOptions, config: Any) -> str:
    """The text of a run's ``config.yaml``."""
    return dump_yaml(
        {
            "waterseg_run": RUN_FILE_FORMAT,
            "pipeline": pipeline,
            "run": options.saved(),
            "config": to_dict(config),
        }
    )


def read_run_file(path: Path) -> RunFile | None:
    """``path`` as a run's ``config.yaml``; None when it is another YAML file (a plain pipeline config).
    A run file that does not parse is a ConfigError naming the file and the problem."""
    import yaml

    from waterseg._yaml import YAMLTooLarge, load_bounded, read_yaml_text

    try:
        text = read_yaml_text(path)
    except YAMLTooLarge as exc:
        raise ConfigError(f"{path}: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file") from None
    try:
        data = load_bounded(text)
    except (YAMLTooLarge, RecursionError, yaml.YAMLError):
        return None  # the config reader says what is wrong with it
    if not isinstance(data, dict) or "waterseg_run" not in data:
        return None
    if data.get("waterseg_run") != RUN_FILE_FORMAT:
        raise ConfigError(
            f"{path}: a run file of format {data.get('waterseg_run')!r}; this waterseg reads format "
            f"{RUN_FILE_FORMAT}"
        )
    extra = set(data) - {"waterseg_run", "pipeline", "run", "config"}
    if extra:
        raise ConfigError(f"{path}: unknown keys {sorted(extra)} in a run file")
    if not isinstance(data.get("pipeline"), str):
        raise ConfigError(f"{path}: a run file names its pipeline (pipeline: stereo)")
    cfg = data.get("config") or {}
    if not isinstance(cfg, dict):
        raise ConfigError(f"{path}: config must be a mapping")
    run = data.get("run") or {}
    if not isinstance(run, dict):
        raise ConfigError(f"{path}: run must be a mapping")
    given = sorted(RUN_TIME_OPTIONS & set(run))
    if given:
        raise ConfigError(
            f"{path}: {', '.join(given)} belong to one invocation, not to a run file; give them on the command "
            f"line (--{given[0].replace('_', '-')}) and delete them from the file"
        )
    return RunFile(data["pipeline"], from_dict(RunOptions, run, f"{path}: run"), cfg, Path(path))
