"""Every pipeline behind one protocol and one registry.

A pipeline is built from its config (and the camera's calibration), knows nothing of files, and offers
:class:`Pipeline`: ``reset()`` at a new sequence, ``step(frame) -> FrameResult`` per frame, ``close()`` at
the end. A :class:`PipelineSpec` says how to build one, which inputs it needs and which convenience flags
its command has; :data:`PIPELINES` holds them by name. Everything that runs a pipeline is generated from
this registry: the ``waterseg run <name>`` commands (their ``--preset`` / ``--config`` / ``--set``), the
runner (:func:`waterseg.run.run`), the ROS 2 node's ``--pipeline`` modes and ``waterseg info``.

Built in (the algorithms live in their own packages; each spec is a few lines here):

- ``stereo`` (FusedWSS): :class:`waterseg.stereo.StereoWaterSegmenter`, spec in
  :mod:`waterseg.pipelines.stereo`;
- ``lidar`` (CM, camera + LiDAR, ``nn`` extra): :class:`waterseg.lidar.LidarCameraWaterSegmenter`, spec in
  :mod:`waterseg.pipelines.lidar`;
- ``mono`` (the learned network on one camera, ``nn`` extra):
  :class:`waterseg.mono.MonoWaterSegmenter`.

A new pipeline is one module with its config dataclass, its class and its spec, plus one line:
``register_pipeline(SPEC)``.

Layer: pipelines and tasks. It imports from its own layer and the ones below (core, building blocks, inputs
and results, algorithms); never from above (tests/test_architecture.py's LAYERS).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from waterseg.errors import ConfigError
from waterseg.registry import Registry
from waterseg.results import FrameResult
from waterseg.roles import ROLES, Role
from waterseg.run_config import RunFile, RunOptions
from waterseg.types import Frame

__all__ = [
    "PIPELINES",
    "Checkpointable",
    "ConfigFlag",
    "Pipeline",
    "PipelineSpec",
    "Prefetching",
    "Selective",
    "get_pipeline",
    "pipeline_names",
    "register_pipeline",
    "unregister_pipeline",
]


@runtime_checkable
class Pipeline(Protocol):
    """What every pipeline offers the runner, the ROS 2 node and a user's own loop.

    A pipeline may also be :class:`Prefetching` (its frames handed to it ahead of their step),
    :class:`Checkpointable` (its temporal state saved for ``--resume``) and :class:`Selective` (it
    leaves out the optional results nothing reads)."""

    def reset(self) -> None:
        """Forget all temporal state (a new sequence starts)."""
        ...

    def step(self, frame: Frame) -> FrameResult:
        """One frame -> its result; a frame the pipeline cannot use raises ValueError / DataError (the
        runner logs it ``failed``), a set-up problem ConfigError (the run ends)."""
        ...

    def close(self) -> None:
        """Release what the pipeline holds (threads, files); it may be stepped again afterwards."""
        ...


@runtime_checkable
class Prefetching(Protocol):
    """A pipeline that starts on frames before their step (optional, beside :class:`Pipeline`): the run
    loop hands ``prefetch`` the frame it is about to step and then the ``lookahead`` frames after it (a
    future while one is being read), so work that depends on the frame alone (the network) runs ahead on
    a thread while this frame's post-processing goes on. Results are the same without it."""

    @property
    def lookahead(self) -> int:
        """How many frames after the one being stepped it wants (at least 1)."""
        ...

    def prefetch(self, frame: Frame | Future[Frame]) -> None:
        """A frame a later step gets, or the future of one still being read."""
        ...


@runtime_checkable
class Selective(Protocol):
    """A pipeline that computes the optional results (:data:`waterseg.results.OPTIONAL_OUTPUTS`: the
    bird's-eye grid) only where they are read (optional, beside :class:`Pipeline`): the run loop tells it,
    once it is built, the ones its sinks read (:attr:`waterseg.sinks.Sink.reads`); the others are None in
    its results. Built on its own, a pipeline computes them all."""

    def select_outputs(self, names: frozenset[str]) -> None:
        """Compute, of the optional results, only ``names`` from the next step on."""
        ...


@runtime_checkable
class Checkpointable(Protocol):
    """A pipeline whose temporal state can be saved and restored exactly (optional, beside
    :class:`Pipeline`): the run loop saves it every ``RunOptions.state_every`` frames, and ``--resume``
    restores the last one and replays the frames after it, so a resumed run gives the same bytes as one
    never stopped without replaying the whole sequence. A pipeline without it is replayed from the start
    of the sequence. The state is plain arrays (saved with numpy, read back without pickle)."""

    def state_dict(self) -> dict[str, Any]:
        """The temporal state after the last step: name -> numpy array (copies)."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s state (a ValueError for one that does not fit this pipeline)."""
        ...


@dataclass(frozen=True)
class ConfigFlag:
    """A convenience flag of ``waterseg run <name>``: ``--flag VALUE`` sets config ``key`` (dotted).
    ``kind``: str, float, int, path (a file; stored as its string), size (``WIDTHxHEIGHT``) or bool (a
    switch that sets True); ``choices``: the allowed values, listed in the help."""

    flag: str
    key: str
    help: str
    kind: str = "str"
    choices: tuple[str, ...] = ()
    #: a setter for a flag whose key depends on the rest of the config (applied after every other flag
    #: and ``--set``): (config, value) -> config
    apply: Callable[[object, object], object] | None = None

    def __post_init__(self) -> None:
        if not self.flag.startswith("--"):
            raise ValueError(f"a flag starts with --, got {self.flag!r}")
        if self.kind not in ("str", "float", "int", "path", "size", "bool"):
            raise ValueError(f"unknown flag kind {self.kind!r}")

    @property
    def dest(self) -> str:
        """The Python name of the flag (``--camera-height`` -> ``camera_height``)."""
        return self.flag[2:].replace("-", "_")


@dataclass(frozen=True)
class PipelineSpec:
    """How to build and feed one pipeline.

    - ``name``: the ``waterseg run <name>`` command, the ROS 2 node's ``--pipeline`` mode;
    - ``summary``: one line for the help and ``waterseg info``;
    - ``config``: the config dataclass; ``presets``: named configs of it (the first is the default unless
      ``default_preset`` names one for what is installed);
    - ``build(config, calibration)``: the pipeline (called again when the calibration changes); raise
      ConfigError for a set-up problem (no calibration, a bad weights file);
    - ``source``: the kind of input its frames come from (a :mod:`waterseg.sources` kind);
    - ``inputs``: its sensor roles (:data:`waterseg.roles.ROLES`), the first being the image every frame
      is keyed on: the bag topic flags of its command and the ROS 2 node's subscriptions come from them;
      ``partner``: the role paired with it by stamp (None: none), which fills that role's Frame field;
    - ``load_calibration``: reads ``--calib FILE``; ``calibration_required``: a frame without one cannot
      be processed;
    - ``calibration_from_camera_info``: builds the calibration from the ROS 2 CameraInfo messages by role
      (stereo);
    - ``adapt(config, options)``: the config as this run needs it (the stereo pipeline computes its
      variant masks only when the run writes them);
    - ``prepare(config)``: before the input is opened, raise for what the config needs and the install
      lacks (a DependencyError naming the extra);
    - ``check(calibration, frame)``: before the pipeline is built, whether this frame fits (raise
      :class:`~waterseg.errors.FrameError`; on the run's first frame it is a set-up error);
    - ``flags``: the convenience flags of its command; ``run_defaults``: :class:`~waterseg.run_config.RunOptions` fields it changes (no bird's-eye view
      without a water plane, ...); ``run_flags``: the optional run flags its command shows;
    - ``summarize(records)``: keys the run's ``summary.json`` gets from its frames' log records (the
      stereo pipeline's camera mounting as learned by the end of the run);
    - ``extra``: the pip extra it needs (None: the core install; "a|b": either).
    """

    name: str
    summary: str
    config: type
    presets: Mapping[str, object]
    build: Callable[[object, object], Pipeline]
    source: str
    inputs: tuple[str, ...] = ("image",)
    partner: str | None = None
    load_calibration: Callable[[Path], object] | None = None
    calibration_required: bool = False
    calibration_from_camera_info: Callable[[Mapping[str, object]], object] | None = None
    check: Callable[[object, Frame], None] | None = None
    adapt: Callable[[object, RunOptions], object] | None = None
    prepare: Callable[[object], None] | None = None
    summarize: Callable[[list[dict[str, Any]]], dict[str, Any]] | None = None
    flags: tuple[ConfigFlag, ...] = ()
    run_defaults: Mapping[str, object] = field(default_factory=dict)
    #: the optional run flags its command shows: "bev" (--no-bev), "variants" (--variants), "imu" (--imu)
    run_flags: tuple[str, ...] = ()
    default_preset: Callable[[], str] | None = None
    extra: str | None = None
    input_help: str = "The input (a dataset layout, a folder, a video or a ROS bag)."

    def __post_init__(self) -> None:
        if not self.presets:
            raise ValueError(f"pipeline {self.name!r} has no presets")
        if self.partner is not None and self.partner not in self.inputs:
            raise ValueError(f"pipeline {self.name!r}: partner {self.partner!r} is not one of its inputs")
        keys = {f.key.split(".")[0] for f in self.flags if f.apply is None}
        fields_ = set(getattr(self.config, "__dataclass_fields__", {}))
        unknown = keys - fields_
        if unknown:
            raise ValueError(f"pipeline {self.name!r}: flags set unknown config keys {sorted(unknown)}")

    @property
    def master(self) -> str:
        """The input role every frame is keyed on (the camera image)."""
        return self.inputs[0]

    def check_roles(self) -> None:
        """A ValueError unless every input is a registered sensor role and the first one a camera image
        (checked when the spec is registered: a new role is registered first)."""
        unknown_roles = [r for r in self.inputs if r not in ROLES]
        if not self.inputs or unknown_roles:
            raise ValueError(
                f"pipeline {self.name!r}: inputs {unknown_roles or '()'} are no sensor roles "
                f"({', '.join(ROLES)}; a new one is waterseg.roles.register_role)"
            )
        if ROLES[self.inputs[0]].field != "image":
            raise ValueError(
                f"pipeline {self.name!r}: its first input {self.inputs[0]!r} is not a camera image"
            )

    def roles(self) -> tuple[Role, ...]:
        """Its input roles' rows of :data:`waterseg.roles.ROLES`."""
        return tuple(ROLES[r] for r in self.inputs)

    def topics_of(self, topics: Mapping[str, str | None]) -> dict[str, str | None]:
        """Bag topics by role for this pipeline: a ConfigError for a role it does not take. ``left`` names
        the camera of a pipeline without a ``left`` role (as runs before the role table wrote it)."""
        out: dict[str, str | None] = {}
        for role, topic in topics.items():
            if topic is None:
                continue
            if role == "left" and "left" not in self.inputs:
                role = self.master
            if role not in self.inputs:
                raise ConfigError(
                    f"the {self.name} pipeline takes no {role!r} topic (its inputs: {', '.join(self.inputs)})"
                )
            out[role] = str(topic)
        return out

    def preset_name(self, preset: str | None) -> str:
        """The preset a run uses when none is named."""
        if preset is not None:
            return preset
        if self.default_preset is not None:
            return self.default_preset()
        return next(iter(self.presets))

    def resolve_config(
        self,
        preset: str | None = None,
        config: str | Path | None = None,
        overrides: Mapping[str, object] | None = None,
    ) -> object:
        """The config of a run: ``config`` (a YAML file: the pipeline's config, or a run's ``config.yaml``)
        or the preset, then ``overrides`` (nested dicts, as ``--set`` gives)."""
        from waterseg.config import resolve_config

        if config is not None:
            from waterseg.run_config import read_run_file

            run_file = read_run_file(Path(config))
            if run_file is not None:
                return self.config_from_run(run_file, overrides)
            return resolve_config(self.config, self.presets, None, config, overrides, "pipeline")
        return resolve_config(
            self.config, self.presets, self.preset_name(preset), None, overrides, "pipeline"
        )

    def config_from_run(self, run_file: RunFile, overrides: Mapping[str, object] | None = None) -> object:
        """The config section of a run's ``config.yaml`` (refused when it is another pipeline's run), then
        ``overrides``."""
        from waterseg.config import apply_overrides

        if run_file.pipeline != self.name:
            raise ConfigError(
                f"{run_file.path}: a {run_file.pipeline} run's config, not a {self.name} one "
                f"(waterseg run --config {run_file.path} repeats it)"
            )
        return apply_overrides(run_file.config_as(self.config), overrides, self.config.__name__)


class _Registry(Registry[PipelineSpec]):
    """The pipelines by name: the built-in ones are imported on first use (their modules import the
    algorithms, which import this package), then plugins' entry points in the ``waterseg.pipelines`` group
    (each a PipelineSpec, or a module with a ``SPEC``), then every :func:`register_pipeline` call. Each
    spec's input roles are checked as it is registered."""

    _BUILTIN = ("waterseg.pipelines.stereo", "waterseg.pipelines.lidar", "waterseg.pipelines.mono")

    def __init__(self) -> None:
        super().__init__("pipeline", entry_points="waterseg.pipelines")
        #: called with (spec, added) when a pipeline is registered (True) or removed (False): the CLI
        #: adds and removes its ``run`` command
        self.listeners: list[Callable[[PipelineSpec, bool], None]] = []

    def _load(self) -> None:
        if self._loaded:
            return
        self._loaded = True
        for module in self._BUILTIN:
            spec = importlib.import_module(module).SPEC
            spec.check_roles()
            self._items.setdefault(spec.name, spec)
        if self._group is not None:
            self._load_entry_points(self._group)

    def register(self, name: str, item: PipelineSpec, *, replace: bool = False) -> PipelineSpec:
        if not isinstance(item, PipelineSpec):  # an entry point may name the spec's module
            item = getattr(item, "SPEC", item)
        if not isinstance(item, PipelineSpec) or item.name != name:
            raise ValueError(
                f"a pipeline registered as {name!r} must be a PipelineSpec named so, got {item!r}"
            )
        item.check_roles()
        old = self._items.get(name)
        if old is not None and not replace and old is not item:
            raise ValueError(f"a pipeline named {name!r} is registered already")
        if old is not None and old is not item:
            for listener in self.listeners:
                listener(old, False)
        self._items[name] = item
        if old is not item:
            for listener in self.listeners:
                listener(item, True)
        return item

    def unregister(self, name: str) -> None:
        spec = self._items.pop(name, None)
        if spec is not None:
            for listener in self.listeners:
                listener(spec, False)


#: every pipeline by name (built in, plugins, then registered)
PIPELINES = _Registry()


def register_pipeline(spec: PipelineSpec, replace: bool = False) -> PipelineSpec:
    """Add ``spec`` to :data:`PIPELINES` (``waterseg run <name>``, the runner, the ROS 2 node and
    ``waterseg info`` pick it up); a second pipeline of the same name is refused unless ``replace``."""
    PIPELINES._load()
    return PIPELINES.register(spec.name, spec, replace=replace)


def unregister_pipeline(name: str) -> None:
    """Remove a registered pipeline (a test's toy, a plugin unloaded)."""
    PIPELINES.unregister(name)


def get_pipeline(name: str) -> PipelineSpec:
    """The spec named ``name``; a ConfigError listing the choices otherwise."""
    return PIPELINES.lookup(name)


def pipeline_names() -> tuple[str, ...]:
    return PIPELINES.names()
