"""The sensor roles, as data: what each input of a pipeline is.

A role is one sensor stream a pipeline takes: the camera image, the right image of a stereo pair, a camera's
CameraInfo, a LiDAR cloud. Its row in :data:`ROLES` says everything the rest of waterseg needs to wire it:

- ``message``: the kind of ROS message it travels in (:data:`MESSAGE_TYPES`: ``image``, ``camera_info``,
  ``points``), which the bag reader checks a topic against and the ROS 2 node subscribes with;
- ``field``: the :class:`~waterseg.types.Frame` field it fills (``image``, ``right``, ``points``; None for a
  CameraInfo, which becomes the frame's calibration);
- ``topic``: the ROS 2 node's default topic;
- ``flags``: the command-line flags that name its topic (``waterseg run``'s bag topics, the node's
  subscriptions), the first being the main one.

A pipeline lists its roles in :attr:`waterseg.pipelines.PipelineSpec.inputs`; everything else (the bag
topic flags of ``waterseg run <name>``, the node's subscriptions and their message types, where a paired
message goes in the frame) is read from this table. A new sensor is one :func:`register_role` call, or an
entry point of a plugin package in the ``waterseg.roles`` group (its object a :class:`Role`).
"""

from __future__ import annotations

from dataclasses import dataclass

from waterseg.registry import Registry

__all__ = [
    "MESSAGE_TYPES",
    "ROLES",
    "Role",
    "get_role",
    "register_role",
    "unregister_role",
]

#: message kind -> the ROS 2 message types of it (the first is what the node subscribes with)
MESSAGE_TYPES: dict[str, tuple[str, ...]] = {
    "image": ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"),
    "camera_info": ("sensor_msgs/msg/CameraInfo",),
    "points": ("sensor_msgs/msg/PointCloud2",),
}
#: the Frame fields a role may fill
FRAME_FIELDS = ("image", "right", "points")


@dataclass(frozen=True)
class Role:
    """One sensor stream: its name, message kind, Frame field, default topic and topic flags."""

    name: str
    message: str
    field: str | None
    topic: str
    flags: tuple[str, ...]
    help: str = ""

    def __post_init__(self) -> None:
        if self.message not in MESSAGE_TYPES:
            raise ValueError(
                f"role {self.name!r}: unknown message kind {self.message!r} ({', '.join(MESSAGE_TYPES)})"
            )
        if self.field is not None and self.field not in FRAME_FIELDS:
            raise ValueError(
                f"role {self.name!r}: unknown Frame field {self.field!r} ({', '.join(FRAME_FIELDS)})"
            )
        if (self.field is None) != (self.message == "camera_info"):
            raise ValueError(f"role {self.name!r}: a CameraInfo fills no Frame field, every other role one")
        if not self.flags or not all(f.startswith("--") for f in self.flags):
            raise ValueError(f"role {self.name!r}: its topic flags start with --, got {self.flags!r}")

    @property
    def msgtypes(self) -> tuple[str, ...]:
        """The ROS 2 message types a topic of this role may hold."""
        return MESSAGE_TYPES[self.message]

    def accepts(self, msgtype: str) -> bool:
        """Whether a topic of ``msgtype`` (ROS 1 ``sensor_msgs/Image`` or ROS 2 ``sensor_msgs/msg/Image``)
        can feed this role."""
        return msgtype.rsplit("/", 1)[-1] in {t.rsplit("/", 1)[-1] for t in self.msgtypes}

    def msgtype_for(self, topic: str) -> str:
        """The message type the node subscribes to ``topic`` with (an image topic ending in
        ``/compressed`` carries CompressedImage)."""
        if self.message == "image" and topic.rstrip("/").endswith("/compressed"):
            return "sensor_msgs/msg/CompressedImage"
        return self.msgtypes[0]

    @property
    def dest(self) -> str:
        """The Python name of its topic option (``topic_left_info``)."""
        return f"topic_{self.name}"


def _same_name(name: str, role: Role) -> None:
    if not isinstance(role, Role) or role.name != name:
        raise ValueError(f"a sensor role registered as {name!r} must be a Role named so, got {role!r}")


#: every role by name (built in, then registered, then plugins' entry points)
ROLES: Registry[Role] = Registry("sensor role", entry_points="waterseg.roles", check=_same_name)


def register_role(role: Role, replace: bool = False) -> Role:
    """Add a sensor role (a thermal camera, a radar image); a second role of the same name is refused unless
    ``replace``."""
    return ROLES.register(role.name, role, replace=replace)


def unregister_role(name: str) -> None:
    """Remove a registered role (a test's sensor)."""
    ROLES.unregister(name)


def get_role(name: str) -> Role:
    """The role named ``name``; a ConfigError listing the roles otherwise."""
    return ROLES.lookup(name)


for _role in (
    Role("image", "image", "image", "/camera/image_raw", ("--image-topic", "--topic"), "the camera image"),
    Role("left", "image", "image", "/stereo/left/image_raw", ("--left-topic",), "the left camera image"),
    Role("right", "image", "right", "/stereo/right/image_raw", ("--right-topic",), "the right camera image"),
    Role(
        "left_info",
        "camera_info",
        None,
        "/stereo/left/camera_info",
        ("--left-info-topic",),
        "the left camera's CameraInfo",
    ),
    Role(
        "right_info",
        "camera_info",
        None,
        "/stereo/right/camera_info",
        ("--right-info-topic",),
        "the right camera's CameraInfo",
    ),
    Role("points", "points", "points", "/lidar/points", ("--points-topic",), "the LiDAR point cloud"),
):
    register_role(_role)
