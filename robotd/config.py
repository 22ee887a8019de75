"""robotd's configuration: one YAML file -> frozen dataclasses, validated at load.

Units: SI (metres, seconds, m/s, rad/s) except angles, which YAML gives in degrees in keys
ending `_deg`; the properties without `_deg` return radians. Precedence: defaults < file <
command-line overrides (`--set key.path=value`).
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from robotd.configload import ConfigError, build, load_yaml

__all__ = ["Config", "ConfigError", "load_config"]


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise ValueError(f"{name}: must be > 0, got {value}")


def _finite(obj: Any) -> None:
    """No NaN or infinity (YAML .nan, .inf) in any number of a config section."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        for x in v if isinstance(v, tuple) else (v,):
            if isinstance(x, float) and not math.isfinite(x):
                raise ValueError(f"{f.name}: must be a finite number, got {x}")


def _nonempty(name: str, value: str) -> None:
    if not value.strip():
        raise ValueError(f"{name}: must not be empty")


@dataclass(frozen=True)
class RobotConfig:
    name: str = "robot"
    # Where maps, features and calibration persist; under systemd $STATE_DIRECTORY wins.
    state_dir: str = "./state"
    radius: float = 0.26  # [m] for safety margins and the navigable area
    save_period: float = 10.0  # [s] maps and features are saved this often (atomically) and at shutdown

    def __post_init__(self) -> None:
        _finite(self)
        if not self.name or not all(c.isalnum() or c in "-_" for c in self.name):
            raise ValueError(f"name: must be letters, digits, '-' or '_' (a Zenoh key chunk), got {self.name!r}")
        _positive("radius", self.radius)
        _positive("save_period", self.save_period)
        _nonempty("state_dir", self.state_dir)


@dataclass(frozen=True)
class B12Config:
    # Placeholder from the 2001 B12 programs; measure it on your base (README: "Calibrating a B12").
    trans_counts_per_cm: float = 140.0
    rot_counts_per_rev: int = 1024
    rotate_sign: Literal[1, -1] = 1

    def __post_init__(self) -> None:
        _finite(self)
        _positive("trans_counts_per_cm", self.trans_counts_per_cm)
        _positive("rot_counts_per_rev", self.rot_counts_per_rev)


@dataclass(frozen=True)
class BaseConfig:
    kind: Literal["arcos", "b12"] = "arcos"
    # A pyserial URL (/dev/ttyS0, socket://host:8101) or sim://pioneer | sim://b12 for the built-in simulator.
    port: str = "sim://pioneer"
    baud: int | None = None  # None: the base's power-up rate (ARCOS 9600, B12 19200)
    subclass: str | None = None  # ARCOS: override the subclass the robot reports (p2dx, p3dx, ...)
    max_v: float = 0.5  # [m/s] commands are clamped to this
    max_omega_deg: float = 60.0  # [deg/s]
    accel: float = 0.3  # [m/s^2]
    rot_accel_deg: float = 100.0  # [deg/s^2]
    enable_motors_on_start: bool = True  # after the first connection only; after a link loss, on command
    b12: B12Config = field(default_factory=B12Config)

    def __post_init__(self) -> None:
        _finite(self)
        _nonempty("port", self.port)
        for n in ("max_v", "max_omega_deg", "accel", "rot_accel_deg"):
            _positive(n, getattr(self, n))
        if self.baud is not None and self.baud not in (9600, 19200, 38400, 57600, 115200):
            raise ValueError(f"baud: must be 9600, 19200, 38400, 57600 or 115200, got {self.baud}")

    @property
    def serial_baud(self) -> int:
        if self.baud is not None:
            return self.baud
        return 19200 if self.kind == "b12" else 9600

    @property
    def max_omega(self) -> float:
        return math.radians(self.max_omega_deg)

    @property
    def rot_accel(self) -> float:
        return math.radians(self.rot_accel_deg)


@dataclass(frozen=True)
class PtuConfig:
    port: str = "sim://ptu"
    baud: int = 9600
    speed_deg: float | None = None  # [deg/s] None = the unit's default
    accel_deg: float | None = None  # [deg/s^2]

    def __post_init__(self) -> None:
        _finite(self)
        _nonempty("port", self.port)
        if self.baud not in (600, 1200, 2400, 4800, 9600, 19200, 38400):
            raise ValueError(f"baud: must be 600, 1200, 2400, 4800, 9600, 19200 or 38400, got {self.baud}")
        for n in ("speed_deg", "accel_deg"):
            if getattr(self, n) is not None:
                _positive(n, getattr(self, n))


@dataclass(frozen=True)
class MountConfig:
    """Camera (or pan-tilt head) on the robot: see mapping/camera.py for the frames."""

    x: float = 0.0
    y: float = 0.0
    z: float = 1.0
    arm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tilt0_deg: float = 0.0
    pan0_deg: float = 0.0

    def __post_init__(self) -> None:
        _finite(self)


@dataclass(frozen=True)
class CameraConfig:
    source: Literal["sim", "v4l2", "replay", "none"] = "sim"
    device: str = "/dev/video0"
    replay: str | None = None  # folder or video for source=replay
    width: int = 640
    height: int = 480
    fps: float = 15.0
    fourcc: str = "MJPG"
    hfov_deg: float = 60.0
    vfov_deg: float | None = None  # None = square pixels
    mount: MountConfig = field(default_factory=MountConfig)
    thumbnail_period: float = 1.0  # [s] camera/jpeg rate
    thumbnail_width: int = 320
    lost_after: float = 2.0  # [s] without a frame -> camera lost, autonomy pauses

    def __post_init__(self) -> None:
        _finite(self)
        for n in ("width", "height", "fps", "hfov_deg", "thumbnail_period", "thumbnail_width", "lost_after"):
            _positive(n, getattr(self, n))
        for n in ("hfov_deg", "vfov_deg"):
            if getattr(self, n) is not None and not 0 < getattr(self, n) < 180:
                raise ValueError(f"{n}: must be between 0 and 180 degrees, got {getattr(self, n)}")
        if len(self.fourcc) != 4:
            raise ValueError(f"fourcc: must be 4 characters, got {self.fourcc!r}")
        if self.source == "replay" and not self.replay:
            raise ValueError("replay: a recording folder or video file is needed for source replay")


@dataclass(frozen=True)
class ControlConfig:
    cmd_timeout: float = 0.6  # [s] a velocity command older than this is replaced by zero
    stop_distance: float = 0.3  # [m] forward motion is vetoed when a front sonar reads less
    plan_timeout: float = 3.0  # [s] an autonomous move older than this is stale: stop
    sip_timeout: float = 1.0  # [s] no status report for this long = link lost
    watchdog_grace: float = 0.5  # [s] the systemd watchdog is fed only if the loop ran this recently
    # near an echo, drive only as fast as still stops before it if the link died now and the base
    # coasted on until its own watchdog stopped it (Pioneer: 2 s); off = brake from the next command
    coast_guard: bool = True

    def __post_init__(self) -> None:
        _finite(self)
        for n in ("cmd_timeout", "stop_distance", "plan_timeout", "sip_timeout", "watchdog_grace"):
            _positive(n, getattr(self, n))


@dataclass(frozen=True)
class MappingConfig:
    methods: tuple[Literal["edges", "focus", "boticelli"], ...] = ()
    params: dict[str, dict[str, Any]] = field(default_factory=dict)  # per-method overrides
    publish_period: float = 1.0  # [s] maximum rate of map/grid, map/features, map/navpoly

    def __post_init__(self) -> None:
        _finite(self)
        _positive("publish_period", self.publish_period)


@dataclass(frozen=True)
class PlanningConfig:
    planner: Literal["grid", "aln"] = "grid"
    params: dict[str, Any] = field(default_factory=dict)
    step: float = 0.3  # [m] longest move of one DRIVE
    goal_tolerance: float = 0.6  # [m] robot centre to goal point (a goal post is itself an obstacle)
    detect_goal: bool = True  # look for the goal post in every LOOK; auto mode may start without a goal
    # explore only within this polygon [[x, y], ...] of the odometry frame (the start pose is the
    # origin, x ahead); empty = anywhere. Where the walls do not close the place off (an open door).
    explore_region: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        _finite(self)
        _positive("step", self.step)
        _positive("goal_tolerance", self.goal_tolerance)
        if self.explore_region and len(self.explore_region) < 3:
            raise ValueError("explore_region: needs at least 3 points (or none)")
        if not all(math.isfinite(v) for q in self.explore_region for v in q):
            raise ValueError("explore_region: points must be finite numbers")


@dataclass(frozen=True)
class ZenohConfig:
    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    connect: tuple[str, ...] = ()
    config_file: str | None = None  # a native zenoh JSON5 file (TLS, ACL, routers) applied first
    multicast_scouting: bool = False
    lease: float = 2.0  # [s] liveliness lease: a hung daemon is seen as lost after this
    allowed_sources: tuple[str, ...] = ()  # when non-empty, commands must carry one of these "source" ids

    def __post_init__(self) -> None:
        _finite(self)
        _positive("lease", self.lease)
        for key, eps in (("listen", self.listen), ("connect", self.connect)):
            for ep in eps:
                proto, _, rest = ep.partition("/")
                if proto not in ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream") or not rest:
                    raise ValueError(f"{key}: bad endpoint {ep!r} (expected e.g. tcp/127.0.0.1:7447)")


@dataclass(frozen=True)
class OdometryNoiseConfig:
    distance_frac: float = 0.01
    heading_deg_per_m: float = 0.5

    def __post_init__(self) -> None:
        _finite(self)
        for n in ("distance_frac", "heading_deg_per_m"):
            if not getattr(self, n) >= 0:
                raise ValueError(f"{n}: must be >= 0, got {getattr(self, n)}")


FAULT_DEVICES = ("pioneer", "b12", "ptu", "camera")
FaultKind = Literal["drop", "garbage", "bitflip", "delay", "mute", "unplug", "errors", "power_cycle"]


def _rate(name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name}: must be a probability in [0, 1], got {value}")


@dataclass(frozen=True)
class FaultConfig:
    """Static wire faults for a simulated link (see drivers/sim/serve.py Faults)."""

    drop_rate: float = 0.0  # per chunk
    garbage_rate: float = 0.0  # per chunk
    bitflip_rate: float = 0.0  # per byte
    error_rate: float = 0.0  # per reply: the device answers an error (PTU `!`)
    delay: float = 0.0  # [s] every chunk to the host

    def __post_init__(self) -> None:
        _finite(self)
        for n in ("drop_rate", "garbage_rate", "bitflip_rate", "error_rate"):
            _rate(n, getattr(self, n))
        if not self.delay >= 0:
            raise ValueError(f"delay: must be >= 0, got {self.delay}")


@dataclass(frozen=True)
class FaultEvent:
    """One scripted fault, run by SimHost: `fault` on `device` from `at` for `duration` [s, sim clock].

    `value` is the rate for drop/garbage/bitflip/errors (default 1.0 for errors, 0.5 otherwise)
    or the delay [s] (default 0.5); mute/unplug/power_cycle take none. `every` repeats it.
    """

    at: float
    device: str
    fault: FaultKind
    duration: float = 1.0
    value: float | None = None
    every: float | None = None

    def __post_init__(self) -> None:
        _finite(self)
        if self.device not in FAULT_DEVICES:
            raise ValueError(f"device: must be one of {' | '.join(FAULT_DEVICES)}, not {self.device!r}")
        if not self.at >= 0:
            raise ValueError(f"at: must be >= 0, got {self.at}")
        _positive("duration", self.duration)
        if self.every is not None and not self.every > self.duration:
            raise ValueError(f"every: must be > duration ({self.duration}), got {self.every}")
        if self.value is not None:
            if self.fault in ("mute", "unplug", "power_cycle"):
                raise ValueError(f"value: {self.fault} takes no value")
            if self.fault == "delay":
                _positive("value", self.value)
            else:
                _rate("value", self.value)
        if self.fault == "power_cycle" and self.device != "ptu":
            raise ValueError(f"fault: power_cycle is only simulated for the ptu, not {self.device}")
        if self.fault == "errors" and self.device not in ("ptu",):
            raise ValueError(f"fault: {self.device} has no error replies in its protocol (ptu has)")

    @property
    def level(self) -> float:
        """The rate or delay to apply."""
        if self.value is not None:
            return self.value
        return 1.0 if self.fault == "errors" else 0.5


@dataclass(frozen=True)
class SimConfig:
    world: str | None = "config/worlds/office.yaml"  # None: a 5 x 5 m walled room, no camera
    time_scale: float = 1.0
    seed: int = 0
    odometry_noise: OdometryNoiseConfig = field(default_factory=OdometryNoiseConfig)
    faults: dict[str, FaultConfig] = field(default_factory=dict)  # per device: pioneer, b12, ptu, camera
    fault_schedule: tuple[FaultEvent, ...] = ()  # scripted faults, run by SimHost

    def __post_init__(self) -> None:
        _finite(self)
        _positive("time_scale", self.time_scale)
        for name in self.faults:
            if name not in FAULT_DEVICES:
                raise ValueError(f"faults: unknown device {name!r} (one of {', '.join(FAULT_DEVICES)})")


@dataclass(frozen=True)
class LoggingConfig:
    level: Literal["debug", "info", "warning", "error"] = "info"
    format: Literal["auto", "json", "console"] = "auto"


@dataclass(frozen=True)
class Config:
    robot: RobotConfig = field(default_factory=RobotConfig)
    base: BaseConfig = field(default_factory=BaseConfig)
    ptu: PtuConfig | None = None
    camera: CameraConfig = field(default_factory=CameraConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    planning: PlanningConfig = field(default_factory=PlanningConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    source: str = field(default="<defaults>", compare=False)  # the file it came from

    @property
    def uses_sim(self) -> bool:
        """Whether any device is the built-in simulator."""
        ports = [self.base.port] + ([self.ptu.port] if self.ptu else [])
        return any(p.startswith("sim://") for p in ports) or self.camera.source == "sim"

    def state_path(self) -> Path:
        return Path(os.environ.get("STATE_DIRECTORY", "").split(":")[0] or self.robot.state_dir)


def _apply_override(data: dict[str, Any], item: str, source: str) -> None:
    key, sep, raw = item.partition("=")
    if not sep or not key:
        raise ConfigError(f"{source}: --set {item!r}: expected key.path=value")
    node = data
    parts = key.split(".")
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"{source}: --set {key}: {p} is not a section")
        node = nxt
    node[parts[-1]] = yaml.safe_load(raw)


def load_config(path: str | Path | None, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """Load, merge overrides and validate; raises ConfigError naming file and key."""
    data: dict[str, Any] = {}
    source = "<defaults>"
    if path is not None:
        p = Path(path)
        source = str(p)
        try:
            data = load_yaml(p)
        except UnicodeDecodeError as exc:
            raise ConfigError(f"{p}: not UTF-8 text: {exc}") from exc
    for item in overrides:
        _apply_override(data, item, source)
    cfg = build(Config, data, source)
    _check_files(cfg, source)
    return _with_source(cfg, source)


def _check_files(cfg: Config, source: str) -> None:
    """Files the config names must exist now (devices may come later; files do not)."""
    files: list[tuple[str, str | None]] = [("zenoh.config_file", cfg.zenoh.config_file)]
    if cfg.uses_sim:
        files.append(("sim.world", cfg.sim.world))
    if cfg.camera.source == "replay":
        files.append(("camera.replay", cfg.camera.replay))
    for key, name in files:
        if name and not Path(name).exists():
            raise ConfigError(f"{source}: {key}: no such file or directory: {name}")


def _with_source(cfg: Config, source: str) -> Config:
    import dataclasses

    return dataclasses.replace(cfg, source=source)
