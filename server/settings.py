"""The console's settings: one frozen tree, layered defaults -> robot TOML -> command-line flags -> overrides.

Every value remembers where it came from (:attr:`Settings.sources`), so ``milr serve --print-config``
can say why the gait loop runs at 50 Hz. The TOML tables the server owns are ``[controller]`` (any
:class:`~server.core.config.ControllerConfig` field) and ``[server]`` (``host``, ``port``, ``headless``,
and, as older files have them, controller fields); ``[bus]`` is parsed by the hardware layer.
An unknown key or a wrong-typed value is refused with the file, the table, the key and the value.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import MappingProxyType
from typing import Any
from urllib.parse import urlsplit

from hardware.arenas import ARENA_KINDS, Arena
from hardware.backends import BACKENDS as BACKEND_TRAITS
from hardware.backends import Backend, traits
from hardware.config import (
    BusOptions,
    ConfigError,
    RobotConfig,
    config_from_dict,
    default_config,
    load_config,
    read_config_toml,
)
from server.core.config import ControllerConfig

BACKENDS: tuple[str, ...] = tuple(BACKEND_TRAITS)

DEFAULT_SOURCE = "default"
"""Source of a value nobody set."""
OVERRIDE_SOURCE = "override"
"""Source of a value from the programmatic ``overrides`` layer."""
ARGUMENT_SOURCE = "argument"
"""Source of ``config_path`` passed to :func:`load_settings` directly (not as the ``--config`` flag)."""


@dataclass(frozen=True, kw_only=True)
class ServerOptions:
    """How the console is served (``[server]`` table)."""

    host: str = "127.0.0.1"
    """Bind address; anything but loopback requires the token printed at start."""
    port: int = 8000
    """TCP port of the API and the web page."""
    headless: bool = False
    """API only, no 3D scene."""
    allowed_origins: tuple[str, ...] = ()
    """Origins (``scheme://host[:port]``) besides the console's own that may send commands and open its
    WebSockets, e.g. a reverse proxy's ``https://robot.lab.example``; their host names are served too."""
    data_dir: Path = Path("trials")
    """Where trials are recorded, one folder each (``--data-dir``; relative to the working directory)."""
    foxglove_port: int | None = None
    """Port of the live, read-only Foxglove WebSocket stream (``--foxglove-port``); None: off."""
    scene_fps: float = 30.0
    """Most frames a second the 3D scene draws (``--scene-fps``, 1..60). Each frame costs the scene's
    process once and then once per viewer; on a small machine a lower rate leaves the others more of
    the cores."""
    scene_shadows: bool = True
    """Whether the 3D view's sun casts shadows (``--scene-shadows``/``--no-scene-shadows``). Each frame
    then draws three shadow maps of 1024x1024 first, whatever the window's size: a small cost on a GPU,
    most of a core under software WebGL (a browser without a GPU draws the idle view at 0.6 cores
    without them against 1.2 with them)."""
    nice: int = -10
    """Niceness of the console process's threads other than the gait thread (which runs SCHED_FIFO):
    the HTTP edge, the recorder. They hold the interpreter lock the gait thread needs, so on a busy
    machine they must not wait behind every other program's time slice. -20..19; 0 leaves it; a negative
    value needs CAP_SYS_NICE or a ``nice`` limit, and without it the console runs at its niceness and
    says so. The 3D scene and the Foxglove front go back to 0, the report children to 10."""

    def __post_init__(self) -> None:
        origins = self.allowed_origins
        if isinstance(origins, list):  # a TOML array
            origins = tuple(origins)
            object.__setattr__(self, "allowed_origins", origins)
        if not isinstance(origins, tuple) or not all(_is_origin(o) for o in origins):
            raise ValueError(f"allowed_origins must be a list of scheme://host[:port] origins, "
                             f"got {origins!r}")
        if not isinstance(self.host, str) or not self.host:
            raise ValueError(f"host must be a non-empty string, got {self.host!r}")
        if isinstance(self.port, bool) or not isinstance(self.port, int) or not 1 <= self.port <= 65535:
            raise ValueError(f"port must be an integer in 1..65535 (a TCP port), got {self.port!r}")
        if not isinstance(self.headless, bool):
            raise ValueError(f"headless must be true or false, got {self.headless!r}")
        if isinstance(self.data_dir, str) and self.data_dir.strip():  # a TOML string
            object.__setattr__(self, "data_dir", Path(self.data_dir))
        if not isinstance(self.data_dir, Path) or not str(self.data_dir).strip():
            raise ValueError(f"data_dir must be a directory path, got {self.data_dir!r}")
        if self.data_dir.exists() and not self.data_dir.is_dir():
            raise ValueError(f"data_dir must be a directory, got {str(self.data_dir)!r}, which is a file")
        fp = self.foxglove_port
        if fp is not None and (isinstance(fp, bool) or not isinstance(fp, int) or not 1 <= fp <= 65535):
            raise ValueError(f"foxglove_port must be an integer in 1..65535 (a TCP port; unset: off), "
                             f"got {fp!r}")
        if not isinstance(self.scene_shadows, bool):
            raise ValueError(f"scene_shadows must be true or false, got {self.scene_shadows!r}")
        fps = self.scene_fps
        if isinstance(fps, bool) or not isinstance(fps, int | float) or not 1 <= fps <= 60:  # refuses nan
            raise ValueError(f"scene_fps must be a number in 1..60 (60: a display's refresh; each frame "
                             f"costs the scene once per viewer), got {fps!r}")
        if isinstance(self.nice, bool) or not isinstance(self.nice, int) or not -20 <= self.nice <= 19:
            raise ValueError(f"nice must be an integer in -20..19 (Linux niceness; 0 leaves it), "
                             f"got {self.nice!r}")


MAX_SIM_SPEED = 1000.0
"""Largest finite ``--sim-speed`` (``max`` is the lockstep mode, as fast as the machine goes)."""


def parse_sim_speed(value: Any) -> float:
    """``--sim-speed``: a number in (0, 1000], or ``"max"`` (math.inf: lockstep, as fast as possible)."""
    if isinstance(value, str):
        text = value.strip().lower()
        if text == "max":
            return math.inf
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"sim.speed must be a number in (0, {MAX_SIM_SPEED:g}] or 'max', "
                             f"got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
        raise ValueError(f"sim.speed must be a number in (0, {MAX_SIM_SPEED:g}] or 'max', got {value!r}")
    if math.isinf(value) and value > 0:
        return math.inf
    if not 0 < value <= MAX_SIM_SPEED:
        raise ValueError(f"sim.speed must be in (0, {MAX_SIM_SPEED:g}] or 'max', got {value!r}")
    return float(value)


def parse_arena(value: Any) -> Arena:
    """An :class:`Arena` from an Arena, a kind name (``"lattice"``) or a table of its fields."""
    if isinstance(value, Arena):
        return value
    if isinstance(value, str):
        if value not in ARENA_KINDS:
            raise ValueError(f"sim.arena must be one of {', '.join(ARENA_KINDS)} (or a table of arena "
                             f"fields), got {value!r}")
        return Arena(kind=value)
    if isinstance(value, Mapping):
        known = tuple(f.name for f in fields(Arena))
        unknown = sorted(set(value) - set(known))
        if unknown:
            raise ValueError(f"sim.arena: unknown keys {unknown}; known keys: {', '.join(known)}")
        return Arena(**value)
    raise ValueError(f"sim.arena must be an arena kind ({', '.join(ARENA_KINDS)}) or a table of arena "
                     f"fields, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class SimOptions:
    """The physics twin (``--backend sim``, ``[sim]`` table; ``[sim.arena]`` for the arena's fields)."""

    speed: float = 1.0
    """Physics seconds per wall second (``--sim-speed``); math.inf (``max``): lockstep, every gait tick
    advances exactly one period of physics, as fast as the machine goes (scripted trials, sweeps)."""
    seed: int = 0
    """Seeds the twin's small initial perturbations (``--sim-seed``)."""
    arena: Arena = field(default_factory=Arena)
    """Ground and obstacles (``--arena KIND``, or the ``[sim.arena]`` table)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "speed", parse_sim_speed(self.speed))
        object.__setattr__(self, "arena", parse_arena(self.arena))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 2**32:
            raise ValueError(f"sim.seed must be an integer in [0, 2^32), got {self.seed!r}")


def _is_origin(origin: Any) -> bool:
    """``http(s)://host[:port]`` with nothing after it (what a browser sends as ``Origin``)."""
    if not isinstance(origin, str):
        return False
    try:
        parts = urlsplit(origin)
        parts.port  # noqa: B018 (raises ValueError for a bad port)
    except ValueError:
        return False
    return (parts.scheme in ("http", "https") and bool(parts.hostname) and parts.path in ("", "/")
            and not parts.query and not parts.fragment and parts.username is None)


_CONTROLLER_FIELDS = tuple(f.name for f in fields(ControllerConfig))
_SERVER_FIELDS = tuple(f.name for f in fields(ServerOptions))
_BUS_FIELDS = tuple(f.name for f in fields(BusOptions))
_SIM_FIELDS = tuple(f.name for f in fields(SimOptions))
_TOP_FIELDS = ("backend", "device", "config_path", "pacing", "emulator_process", "lockstep")

SETTING_NAMES: tuple[str, ...] = (
    *_TOP_FIELDS,
    *(f"server.{n}" for n in _SERVER_FIELDS),
    *(f"bus.{n}" for n in _BUS_FIELDS),
    *(f"controller.{n}" for n in _CONTROLLER_FIELDS),
    *(f"sim.{n}" for n in _SIM_FIELDS),
)
"""Every dotted setting name, in the order :func:`format_settings` lists them (the keys of ``sources``)."""

FLAG_NAMES: Mapping[str, str] = MappingProxyType(
    {
        "backend": "--backend",
        "device": "--device",
        "config_path": "--config",
        "bus.baud": "--baud",
        "server.host": "--host",
        "server.port": "--port",
        "server.headless": "--headless",
        "server.data_dir": "--data-dir",
        "server.foxglove_port": "--foxglove-port",
        "server.scene_fps": "--scene-fps",
        "server.scene_shadows": "--scene-shadows",
        "controller.rate_hz": "--rate",
        "controller.deadman_s": "--deadman-s",
        "sim.speed": "--sim-speed",
        "sim.seed": "--sim-seed",
        "sim.arena": "--arena",
    }
)
"""Dotted setting name -> the ``milr serve`` flag that sets it (the keys ``flags`` may hold)."""

_SETTABLE = frozenset(
    {"backend", "device", "pacing", "emulator_process", "lockstep", "bus.baud",
     *(n for n in SETTING_NAMES if n.startswith(("server.", "controller.", "sim.")))}
)
"""Names the flag and override layers may set; the other bus options come from the TOML only."""


def _check_top(name: str, value: Any) -> Any:
    if name == "backend" and value not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {value!r}")
    if name == "device" and value is not None and (not isinstance(value, str) or not value):
        raise ValueError(f"device must be a serial device path, got {value!r}")
    if name == "config_path" and value is not None and not isinstance(value, Path):
        raise ValueError(f"config_path must be a Path, got {value!r}")
    if name in ("pacing", "emulator_process", "lockstep") and not isinstance(value, bool):
        raise ValueError(f"{name} must be true or false, got {value!r}")
    return value


@dataclass(frozen=True, kw_only=True)
class Settings:
    """Everything ``milr serve`` needs, and where each value came from.

    Build it with :func:`load_settings`; ``dataclasses.replace`` on it keeps the old ``sources``.
    """

    backend: Backend = "emulator"
    """Which robot: the Protocol 2.0 emulator, real servos behind a U2D2, or the MuJoCo twin (``sim``)."""
    device: str | None = None
    """Serial device of the U2D2 (dynamixel backend only)."""
    config_path: Path | None = None
    """The robot TOML the values were read from; None for the built-in defaults."""
    pacing: bool = True
    """Emulator replies at wire speed (tests turn it off to run faster)."""
    emulator_process: bool = True
    """Run the emulated bus in a child process (``milr emulate`` on a pty, as a U2D2 would be), so it does
    not share the server's GIL; False runs it in the server's process (tests that inject faults through
    ``robot.emulator``)."""
    lockstep: bool = False
    """The emulator in lockstep with the gait loop (``milr trial --lockstep``, the test suite): its servos
    move one gait period per tick and the loop never waits, so a script runs as fast as the machine goes.
    Emulator only, in this process and unpaced (``pacing`` and ``emulator_process`` false); the twin's
    lockstep is ``sim.speed = "max"``."""
    robot: RobotConfig = field(default_factory=default_config)
    """Geometry, motor plan, calibration and bus options (the baud rate is ``robot.bus.baud``)."""
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    """Gait loop, safety layer and telemetry tunables."""
    server: ServerOptions = field(default_factory=ServerOptions)
    """Bind address, port and whether to run the 3D scene."""
    sim: SimOptions = field(default_factory=SimOptions)
    """The physics twin's speed, seed and arena (``--backend sim`` only)."""
    sources: Mapping[str, str] = field(default_factory=dict)
    """Dotted setting name (see :data:`SETTING_NAMES`) -> ``"default"``, ``"file <path>"``,
    ``"flag --name"``, ``"override"`` or (``config_path`` only) ``"argument"``."""

    def __post_init__(self) -> None:
        for name in _TOP_FIELDS:
            _check_top(name, getattr(self, name))
        for name, kind in (("robot", RobotConfig), ("controller", ControllerConfig),
                           ("server", ServerOptions), ("sim", SimOptions)):
            if not isinstance(getattr(self, name), kind):
                raise ValueError(f"{name} must be a {kind.__name__}, got {getattr(self, name)!r}")
        takes_lockstep = traits(self.backend).lockstep_setting
        if self.lockstep and (not takes_lockstep or self.pacing or self.emulator_process):
            raise ValueError(
                "lockstep: only the emulator runs in lockstep, in this process and unpaced (pacing = false, "
                f"emulator_process = false; the twin's is sim.speed = 'max'), got backend={self.backend!r}, "
                f"pacing={self.pacing}, emulator_process={self.emulator_process}")
        if traits(self.backend).real_hardware and self.device is None:
            raise ValueError("device: the dynamixel backend needs --device (the U2D2's serial port)")
        unknown = sorted(set(self.sources) - set(SETTING_NAMES))
        if unknown:
            raise ValueError(f"sources: unknown setting names {unknown}; known: {list(SETTING_NAMES)}")
        object.__setattr__(self, "sources", MappingProxyType(dict(self.sources)))


def _validator(name: str) -> Callable[[Any], Any]:
    """A function that checks one value of ``name`` and returns it normalised; ValueError names it."""
    group, _, key = name.rpartition(".")
    if group == "controller":
        # Each ControllerConfig bound concerns one field, so a one-field instance checks a value alone
        # and its error can be blamed on the layer that brought the value in.
        spec = ControllerConfig.__dataclass_fields__.get(key)
        whole = spec is not None and type(spec.default) is int

        def check(v: Any) -> Any:
            value = getattr(ControllerConfig(**{key: v}), key)
            if isinstance(value, bool | str):
                return value
            return int(value) if whole else float(value)

        return check
    if group == "server":
        return lambda v: getattr(ServerOptions(**{key: v}), key)
    if group == "sim":
        return lambda v: getattr(SimOptions(**{key: v}), key)
    return lambda v: _check_top(name, v)


def check_setting(name: str, value: Any) -> Any:
    """``value`` checked as the setting ``name`` (a dotted name of :data:`SETTING_NAMES` that flags or
    overrides may set) and normalised, by the same check a TOML value gets; ValueError names the setting,
    the bound and the value. The command line's flag types call it, so a flag is refused while parsing."""
    if name not in _SETTABLE or name == "bus.baud":
        raise ValueError(f"check_setting: {name!r} is not a setting checked alone")
    return _validator(name)(value)


def _read_robot(path: Path | None) -> tuple[RobotConfig, Mapping[str, Any]]:
    """The robot config and the raw TOML it came from (empty when there is no file)."""
    if path is None:
        return default_config(), {}
    try:
        raw = read_config_toml(path)  # size-bounded before it is parsed (hardware.config.MAX_TOML_BYTES)
    except FileNotFoundError:
        # The hardware layer's rule: a config that does not exist yet means the defaults.
        return load_config(path), {}
    return config_from_dict(raw, source=path), raw


def _with_baud(robot: RobotConfig, baud: Any, where: str) -> RobotConfig:
    if isinstance(baud, bool) or not isinstance(baud, int):
        raise ValueError(f"{where}: baud must be an integer, got {baud!r}")
    try:
        # RobotConfig checks the rate is a Dynamixel one and within what its motor models accept.
        return dataclasses.replace(robot, bus=dataclasses.replace(robot.bus, baud=baud))
    except ConfigError as exc:
        raise ValueError(f"{where}: {exc}") from None


def _flag_label(name: str, value: Any) -> str:
    flag = FLAG_NAMES[name]
    return f"--no-{flag[2:]}" if value is False else flag


def load_settings(
    *,
    config_path: Path | None = None,
    flags: Mapping[str, Any] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> Settings:
    """Defaults, then the robot TOML at ``config_path``, then ``flags``, then ``overrides``.

    ``flags`` are the command-line values keyed by dotted name (the keys of :data:`FLAG_NAMES`, which
    include ``config_path`` for ``--config``); a None flag was not given and overrides nothing.
    ``overrides`` (tests, benchmarks) may set any settable name, a ControllerConfig field also by its
    bare name (``{"ramp_s": 0.3}``). Raises :class:`~hardware.config.ConfigError` for a bad file and
    ValueError for a bad flag or override, naming the key and the value.
    """
    sources = dict.fromkeys(SETTING_NAMES, DEFAULT_SOURCE)
    flags = dict(flags or {})
    unknown = sorted(set(flags) - set(FLAG_NAMES))
    if unknown:
        raise ValueError(f"flags: unknown setting names {unknown}; known: {list(FLAG_NAMES)}")

    flag_path = flags.pop("config_path", None)
    if flag_path is not None and config_path is not None:
        raise ValueError("config_path: given both as an argument and as the --config flag")
    if flag_path is not None:
        config_path, sources["config_path"] = flag_path, f"flag {FLAG_NAMES['config_path']}"
    elif config_path is not None:
        sources["config_path"] = ARGUMENT_SOURCE
    path = None if config_path is None else Path(config_path)

    robot, raw = _read_robot(path)
    values: dict[str, Any] = {}
    file_source = f"file {path}"
    bus_table = raw.get("bus", {})
    for key in _BUS_FIELDS:
        if key in bus_table:
            sources[f"bus.{key}"] = file_source

    sim_table = robot.extra.get("sim", {})
    if not isinstance(sim_table, Mapping):
        raise ConfigError(f"{path}: [sim] must be a table, got {sim_table!r}")
    for key, value in sim_table.items():
        if key not in _SIM_FIELDS:
            raise ConfigError(f"{path}: unknown key {key!r} in [sim]; known keys: {', '.join(_SIM_FIELDS)}")
        try:
            values[f"sim.{key}"] = _validator(f"sim.{key}")(value)
        except ValueError as exc:
            raise ConfigError(f"{path}: [sim] {exc}") from None
        sources[f"sim.{key}"] = file_source

    for table in ("controller", "server"):
        entries = robot.extra.get(table, {})
        if not isinstance(entries, Mapping):
            raise ConfigError(f"{path}: [{table}] must be a table, got {entries!r}")
        known = (*_SERVER_FIELDS, *_CONTROLLER_FIELDS) if table == "server" else _CONTROLLER_FIELDS
        for key, value in entries.items():
            if key not in known:
                raise ConfigError(
                    f"{path}: unknown key {key!r} in [{table}]; known keys: {', '.join(known)}"
                )
            name = f"server.{key}" if table == "server" and key in _SERVER_FIELDS else f"controller.{key}"
            if name in values:
                raise ConfigError(f"{path}: {key!r} is set in both [controller] and [server]; keep one")
            try:
                values[name] = _validator(name)(value)
            except ValueError as exc:
                raise ConfigError(f"{path}: [{table}] {exc}") from None
            sources[name] = file_source

    def take(name: str, value: Any, where: str, source: str) -> None:
        nonlocal robot
        if name == "bus.baud":
            robot = _with_baud(robot, value, where)
        else:
            try:
                values[name] = _validator(name)(value)
            except ValueError as exc:
                raise ValueError(f"{where}: {exc}") from None
        sources[name] = source

    for name, value in flags.items():
        if value is None:
            continue
        label = f"flag {_flag_label(name, value)}"
        take(name, value, label, label)

    seen: set[str] = set()
    for key, value in (overrides or {}).items():
        name = f"controller.{key}" if key in _CONTROLLER_FIELDS else key
        if name not in _SETTABLE:
            raise ValueError(f"overrides: unknown setting {key!r}; known: {sorted(_SETTABLE)} "
                             f"(or a controller field by its bare name)")
        if name in seen:
            raise ValueError(f"overrides: {name} is given twice (by its bare and its dotted name)")
        seen.add(name)
        take(name, value, f"override {name}", OVERRIDE_SOURCE)

    def group(prefix: str) -> dict[str, Any]:
        return {k.removeprefix(prefix): v for k, v in values.items() if k.startswith(prefix)}

    return Settings(
        **{k: v for k, v in values.items() if "." not in k},
        config_path=path,
        robot=robot,
        controller=ControllerConfig(**group("controller.")),
        server=ServerOptions(**group("server.")),
        sim=SimOptions(**group("sim.")),
        sources=sources,
    )


def _show(value: Any) -> str:
    if value is None:
        return "(none)"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "max" if value == math.inf else f"{value:g}"
    if isinstance(value, tuple):
        return ", ".join(map(str, value)) or "(none)"
    if isinstance(value, Arena):
        return value.kind if value == Arena(kind=value.kind) else repr(value)
    return str(value)


def setting_values(settings: Settings) -> dict[str, Any]:
    """Dotted setting name -> effective value, in :data:`SETTING_NAMES` order."""
    groups: Mapping[str, Any] = {"server": settings.server, "bus": settings.robot.bus,
                                 "controller": settings.controller, "sim": settings.sim}
    out: dict[str, Any] = {}
    for name in SETTING_NAMES:
        group, _, key = name.rpartition(".")
        out[name] = getattr(groups[group] if group else settings, key)
    return out


def format_settings(settings: Settings) -> str:
    """A table of every setting, one line each: dotted name, effective value, where it came from."""
    rows = [("setting", "value", "source")]
    for name, value in setting_values(settings).items():
        shown = _show(value)
        if name == "config_path" and value is not None and not value.exists():
            shown += " (not found: robot defaults)"
        rows.append((name, shown, settings.sources.get(name, "unrecorded")))
    w_name = max(len(r[0]) for r in rows)
    w_value = max(len(r[1]) for r in rows)
    return "\n".join(f"{n:<{w_name}}  {v:<{w_value}}  {s}" for n, v, s in rows)
