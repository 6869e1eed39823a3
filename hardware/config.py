"""The robot config file (TOML): geometry, motor ID plan, direction signs, calibration zeros, bus options.

``load_config(None)`` gives the defaults; a file overrides any of them. Tables the hardware layer does
not own (``[controller]``, ``[server]``) are kept raw in :attr:`RobotConfig.extra` for the server.
``milr calibrate`` writes ``[calibration.zeros]`` through :func:`save_calibration`, keeping the rest of
the file.
"""

from __future__ import annotations

import dataclasses
import errno
import operator
import os
import stat
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

import tomli_w

from hardware.control_table import (
    BAUD_RATES,
    BAUD_REGISTER_BY_RATE,
    MODELS_BY_NUMBER,
    XC330_T288,
    XL2430_W250,
    MotorModel,
    watchdog_units,
)
from kinematics import RobotGeometry

FastSyncRead = Literal["auto", "on", "off"]

DEFAULT_BAUD = 1_000_000
SERVER_TABLES = ("controller", "server", "sim")
"""Top-level tables left to the server, exposed raw as ``RobotConfig.extra``."""


class ConfigError(ValueError):
    """The config file is malformed; the message names the file, the key and the value."""


MAX_TOML_BYTES = 1 << 20
"""Largest TOML file the console reads (robot config, trial script, sweep grid), bytes: 1 MiB. The real
ones are a few KiB (the default robot config is 2 KiB, the longest shipped script under 3 KiB); tomllib
holds the whole text and its tree in memory, so a file of any size would be memory and seconds of parsing
before the first check."""


class TomlTooLargeError(ValueError):
    """A TOML file over :data:`MAX_TOML_BYTES`; the message names the bound and the size (the caller's
    error adds the file)."""


def read_toml_text(path: Path, *, max_bytes: int = MAX_TOML_BYTES) -> str:
    """The UTF-8 text of the TOML file at ``path``, read with a size bound before anything is parsed.

    TomlTooLargeError over ``max_bytes`` (by its size, or by what a read returns: a file that grows);
    OSError when it cannot be opened or is not a regular file (a FIFO or a device, which could block or
    never end: opened non-blocking, so neither waits); UnicodeDecodeError for text that is not UTF-8.
    """
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise OSError(errno.EINVAL, f"{path} is not a regular file")
        if st.st_size > max_bytes:
            raise TomlTooLargeError(f"the file is {st.st_size} bytes, over the {max_bytes}-byte bound of a "
                                    f"TOML file")
        chunks: list[bytes] = []
        size = 0
        while size <= max_bytes and (chunk := os.read(fd, max_bytes + 1 - size)):
            chunks.append(chunk)
            size += len(chunk)
    finally:
        os.close(fd)
    if size > max_bytes:
        raise TomlTooLargeError(f"the file grew past the {max_bytes}-byte bound of a TOML file while it was "
                                f"read")
    return b"".join(chunks).decode("utf-8")


MAX_HEALTH_EVERY = 6000
"""The most read() calls between two health reads: once a minute at 100 Hz."""


@dataclass(frozen=True)
class BusOptions:
    """How the bus is driven (``[bus]`` table)."""

    baud: int = DEFAULT_BAUD
    """Bus baud rate, bits/s (1 Mbps default, 4 Mbps the U2D2's maximum)."""
    timeout_margin_ms: float = 4.0
    """Fixed slack added to every packet deadline on top of its wire time, ms."""
    retries: int = 1
    """Extra attempts of a failed read before its typed error is raised (bounded)."""
    watchdog_ms: int = 200
    """Bus Watchdog (98) while the console drives, ms (multiple of 20; 0 = off)."""
    health_every: int = 10
    """Read Hardware Error Status, voltage and temperature every this many read() calls (0 = never; at
    most ``MAX_HEALTH_EVERY``)."""
    fast_sync_read: FastSyncRead = "auto"
    """Fast Sync Read for the rolling-base group: auto = when every motor's firmware allows it."""


@dataclass(frozen=True)
class RobotConfig:
    """Everything the hardware layer needs to drive one robot."""

    geometry: RobotGeometry
    """Robot dimensions and ratios (kinematics)."""
    cable_left_ids: tuple[int, ...]
    """Motor ID spooling the left cable of joint i (i = 0..N-1 from the head)."""
    cable_right_ids: tuple[int, ...]
    """Motor ID spooling the right cable of joint i."""
    roll_ids: tuple[int, ...]
    """Motor ID of the rolling base of joint i."""
    cable_model: int = XL2430_W250.number
    """Model Number expected at every cable ID (1090 = 2XL430-W250)."""
    roll_model: int = XC330_T288.number
    """Model Number expected at every roll ID (1220 = XC330-T288)."""
    signs: Mapping[int, int] = field(default_factory=dict)
    """Direction sign per motor ID, +1 or -1. With +1 increasing ticks reels the cable in and
    increases the roll angle. IDs not listed are +1."""
    zeros: Mapping[int, int] | None = None
    """Calibration zero (Present Position, ticks) per motor ID with the robot straight and its planes
    aligned; None until ``milr calibrate`` has run."""
    bus: BusOptions = field(default_factory=BusOptions)
    """Bus options."""
    extra: Mapping[str, Any] = field(default_factory=dict)
    """Raw top-level tables owned by the server (``controller``, ``server``)."""
    source: Path | None = None
    """The file this config was loaded from, if any."""

    def __post_init__(self) -> None:
        n = self.geometry.n_joints
        for name in ("cable_left_ids", "cable_right_ids", "roll_ids"):
            try:
                ids = tuple(operator.index(i) for i in getattr(self, name))
            except TypeError:
                raise ConfigError(
                    f"motors.{name}: expected a list of integer motor IDs, got {getattr(self, name)!r}"
                ) from None
            object.__setattr__(self, name, ids)
            if len(ids) != n:
                raise ConfigError(f"motors.{name}: expected {n} IDs (one per joint), got {len(ids)}: {ids}")
            for i in ids:
                if not 0 <= i <= 252:
                    raise ConfigError(f"motors.{name}: ID {i} is outside 0..252")
        all_ids = self.all_ids
        if len(set(all_ids)) != len(all_ids):
            dup = sorted({i for i in all_ids if all_ids.count(i) > 1})
            raise ConfigError(f"motors: IDs {dup} are used more than once")
        for key in ("cable_model", "roll_model"):
            num = getattr(self, key)
            if num not in MODELS_BY_NUMBER:
                raise ConfigError(
                    f"motors.{key}: unknown model number {num}; known: {sorted(MODELS_BY_NUMBER)}"
                )
        register = BAUD_REGISTER_BY_RATE.get(self.bus.baud)
        if register is None:
            rates = list(BAUD_REGISTER_BY_RATE)
            raise ConfigError(f"bus.baud: {self.bus.baud} is not a Dynamixel rate {rates}")
        for key in ("cable_model", "roll_model"):
            model = MODELS_BY_NUMBER[getattr(self, key)]
            if register > model.max_baud_register:
                raise ConfigError(
                    f"bus.baud: {self.bus.baud} bps is more than the {model.name} accepts "
                    f"(max {BAUD_RATES[model.max_baud_register]} bps)"
                )
        signs = {int(k): int(v) for k, v in self.signs.items()}
        for mid, s in signs.items():
            if mid not in all_ids:
                raise ConfigError(f"motors.signs: ID {mid} is not in the motor ID plan {list(all_ids)}")
            if s not in (1, -1):
                raise ConfigError(f"motors.signs.{mid}: sign must be +1 or -1, got {s}")
        object.__setattr__(self, "signs", MappingProxyType({i: signs.get(i, 1) for i in all_ids}))
        if self.zeros is not None:
            zeros = {int(k): int(v) for k, v in self.zeros.items()}
            missing = [i for i in all_ids if i not in zeros]
            unknown = sorted(set(zeros) - set(all_ids))
            if missing or unknown:
                raise ConfigError(
                    f"calibration.zeros: must hold exactly the motor IDs {list(all_ids)}; "
                    f"missing {missing}, not in the plan {unknown}"
                )
            object.__setattr__(self, "zeros", MappingProxyType({i: zeros[i] for i in all_ids}))
        object.__setattr__(self, "extra", MappingProxyType(dict(self.extra)))

    @property
    def n_joints(self) -> int:
        return self.geometry.n_joints

    @property
    def cable_ids(self) -> tuple[int, ...]:
        """Cable motor IDs, left then right, joint by joint (1, 2, 3, 4, ... by default)."""
        return tuple(i for pair in zip(self.cable_left_ids, self.cable_right_ids, strict=True) for i in pair)

    @property
    def all_ids(self) -> tuple[int, ...]:
        """Every motor ID: cable motors first, then rolling bases."""
        return self.cable_ids + self.roll_ids

    @property
    def calibrated(self) -> bool:
        return self.zeros is not None

    def model_of(self, motor_id: int) -> MotorModel:
        """The model expected at an ID."""
        if motor_id in self.roll_ids:
            return MODELS_BY_NUMBER[self.roll_model]
        if motor_id in self.cable_ids:
            return MODELS_BY_NUMBER[self.cable_model]
        raise KeyError(f"motor ID {motor_id} is not in the robot's ID plan {list(self.all_ids)}")

    def with_zeros(self, zeros: Mapping[int, int] | None) -> RobotConfig:
        """A copy with other calibration zeros."""
        return dataclasses.replace(self, zeros=None if zeros is None else dict(zeros))


def default_ids(n_joints: int) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]:
    """The default ID plan: joint i has cable IDs 2i+1 (left), 2i+2 (right) and roll ID 2N+1+i."""
    left = tuple(2 * i + 1 for i in range(n_joints))
    right = tuple(2 * i + 2 for i in range(n_joints))
    roll = tuple(2 * n_joints + 1 + i for i in range(n_joints))
    return left, right, roll


def default_config(geometry: RobotGeometry | None = None) -> RobotConfig:
    """The defaults of the six-module robot (or of another geometry)."""
    geometry = geometry or RobotGeometry()
    left, right, roll = default_ids(geometry.n_joints)
    return RobotConfig(geometry=geometry, cable_left_ids=left, cable_right_ids=right, roll_ids=roll)


# --- TOML ----------------------------------------------------------------------------------------

_BUS_KEYS = {f.name for f in dataclasses.fields(BusOptions)}
_MOTOR_KEYS = {"cable_left_ids", "cable_right_ids", "roll_ids", "cable_model", "roll_model", "signs"}
_TOP_KEYS = {"geometry", "motors", "bus", "calibration", *SERVER_TABLES}


def _check_keys(table: Mapping[str, Any], allowed: set[str], where: str, src: str) -> None:
    for key in table:
        if key not in allowed:
            raise ConfigError(f"{src}: unknown key {where}{key!r}; allowed: {sorted(allowed)}")


def _id_map(table: Any, where: str, src: str) -> dict[int, int]:
    if not isinstance(table, Mapping):
        raise ConfigError(f"{src}: {where} must be a table of motor ID = value, got {table!r}")
    out: dict[int, int] = {}
    for k, v in table.items():
        try:
            mid = int(k)
        except ValueError:
            raise ConfigError(f"{src}: {where}: key {k!r} is not a motor ID") from None
        if not isinstance(v, int) or isinstance(v, bool):
            raise ConfigError(f"{src}: {where}.{k}: expected an integer, got {v!r}")
        out[mid] = v
    return out


def config_from_dict(data: Mapping[str, Any], *, source: Path | None = None) -> RobotConfig:
    """Build a config from parsed TOML; every unknown key is an error naming it."""
    src = str(source) if source else "config"
    _check_keys(data, _TOP_KEYS, "", src)
    geo_table = data.get("geometry", {})
    geo_fields = {f.name for f in dataclasses.fields(RobotGeometry) if f.init}
    _check_keys(geo_table, geo_fields, "geometry.", src)
    try:
        geometry = RobotGeometry(**geo_table)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{src}: [geometry]: {exc}") from exc
    left, right, roll = default_ids(geometry.n_joints)
    motors = data.get("motors", {})
    _check_keys(motors, _MOTOR_KEYS, "motors.", src)
    bus_table = data.get("bus", {})
    _check_keys(bus_table, _BUS_KEYS, "bus.", src)
    try:
        bus = BusOptions(**bus_table)
    except TypeError as exc:
        raise ConfigError(f"{src}: [bus]: {exc}") from exc
    _validate_bus(bus, src)
    calib = data.get("calibration", {})
    _check_keys(calib, {"zeros"}, "calibration.", src)
    zeros = _id_map(calib["zeros"], "calibration.zeros", src) if "zeros" in calib else None
    try:
        return RobotConfig(
            geometry=geometry,
            cable_left_ids=motors.get("cable_left_ids", left),
            cable_right_ids=motors.get("cable_right_ids", right),
            roll_ids=motors.get("roll_ids", roll),
            cable_model=motors.get("cable_model", XL2430_W250.number),
            roll_model=motors.get("roll_model", XC330_T288.number),
            signs=_id_map(motors.get("signs", {}), "motors.signs", src),
            zeros=zeros,
            bus=bus,
            extra={k: data[k] for k in SERVER_TABLES if k in data},
            source=source,
        )
    except ConfigError as exc:
        raise ConfigError(f"{src}: {exc}") from None


_NUMBER_TYPES: Mapping[str, tuple[type, ...]] = {"int": (int,), "float": (int, float)}


def _validate_bus(bus: BusOptions, src: str) -> None:
    # TOML gives strings as easily as numbers: check the type first, so the bound checks below can compare.
    for f in dataclasses.fields(BusOptions):
        types = _NUMBER_TYPES.get(str(f.type))
        value = getattr(bus, f.name)
        if types is not None and (isinstance(value, bool) or not isinstance(value, types)):
            kind = "a number" if float in types else "an integer"
            raise ConfigError(f"{src}: bus.{f.name}: expected {kind}, got {value!r}")
    if bus.baud not in BAUD_REGISTER_BY_RATE:
        rates = list(BAUD_REGISTER_BY_RATE)
        raise ConfigError(f"{src}: bus.baud: {bus.baud} is not a Dynamixel rate {rates}")
    if not 0.0 < bus.timeout_margin_ms <= 100.0:
        raise ConfigError(f"{src}: bus.timeout_margin_ms: must be in (0, 100], got {bus.timeout_margin_ms}")
    if not 0 <= bus.retries <= 5:
        raise ConfigError(f"{src}: bus.retries: must be in 0..5, got {bus.retries}")
    try:
        watchdog_units(bus.watchdog_ms, field="bus.watchdog_ms")
    except ValueError as exc:
        raise ConfigError(f"{src}: {exc}") from None
    if not 0 <= bus.health_every <= MAX_HEALTH_EVERY:
        raise ConfigError(f"{src}: bus.health_every: must be in [0, {MAX_HEALTH_EVERY}] (0: never; at most "
                          f"once a minute at 100 Hz, so an overheating motor is seen in time), got "
                          f"{bus.health_every}")
    if bus.fast_sync_read not in ("auto", "on", "off"):
        raise ConfigError(f"{src}: bus.fast_sync_read: must be auto, on or off, got {bus.fast_sync_read!r}")


def read_config_toml(path: Path) -> dict[str, Any]:
    """The parsed TOML of the robot config at ``path``, read with :func:`read_toml_text`'s size bound.

    ConfigError naming the file for one that is too large, unreadable, not UTF-8 or not TOML;
    FileNotFoundError is left to the caller (a config that does not exist yet means the defaults).
    """
    try:
        text = read_toml_text(path)
    except FileNotFoundError:
        raise
    except TomlTooLargeError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the config: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text: {exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc


def load_config(path: Path | None, *, calibration: bool = True) -> RobotConfig:
    """Defaults when ``path`` is None or does not exist; else the file's values over the defaults.

    ``calibration=False`` ignores ``[calibration]`` (what ``milr calibrate`` does before replacing it).
    """
    if path is None:
        return default_config()
    path = Path(path)
    if not path.exists():
        return dataclasses.replace(default_config(), source=path)
    data = read_config_toml(path)
    if not calibration:
        data.pop("calibration", None)
    return config_from_dict(data, source=path)


def save_calibration(path: Path, zeros: Mapping[int, int]) -> RobotConfig:
    """Store calibration zeros in the config file, creating it from the defaults if missing.

    Every value in an existing file is kept (its comments are not: the TOML is rewritten). The result
    is validated before the file is replaced, so a bad zero set leaves the file as it was.
    """
    path = Path(path)
    table = {str(k): int(v) for k, v in sorted(zeros.items())}
    if path.exists():
        data: dict[str, Any] = read_config_toml(path)
        data.setdefault("calibration", {})["zeros"] = table
        text = tomli_w.dumps(data)
    else:
        # A new file keeps the commented defaults, with the zeros appended.
        text = default_config_toml() + tomli_w.dumps({"calibration": {"zeros": table}})
    config = config_from_dict(tomllib.loads(text), source=path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return config


def default_config_toml() -> str:
    """The default config file, commented."""
    cfg = default_config()
    g = cfg.geometry
    geo_lines = []
    for f in dataclasses.fields(RobotGeometry):
        if not f.init:
            continue
        value = getattr(g, f.name)
        geo_lines.append(f"# {f.name} = {value!r}")
    b = cfg.bus
    return "\n".join(
        [
            "# Morphing MILR robot config. Every value is optional; these are the defaults.",
            "",
            "[bus]",
            f"baud = {b.baud}",
            "# Slack added to each packet deadline on top of its wire time (the SDK's fixed floor is 34 ms).",
            f"timeout_margin_ms = {b.timeout_margin_ms}",
            f"retries = {b.retries}",
            "# Bus Watchdog while the console drives (multiple of 20 ms, 0 = off).",
            f"watchdog_ms = {b.watchdog_ms}",
            "# Hardware Error Status, voltage and temperature every this many reads.",
            f"health_every = {b.health_every}",
            '# "auto": Fast Sync Read for the XC330 group when their firmware allows it.',
            f'fast_sync_read = "{b.fast_sync_read}"',
            "",
            "[geometry]",
            "# Overrides of kinematics.RobotGeometry (SI units, radians). Lc, Lj, the pulley radius and the",
            "# slack rate are placeholders: measure them on your robot.",
            *geo_lines,
            "",
            "[motors]",
            "# Joint i = 0..N-1 from the head: left cable 2i+1, right cable 2i+2, rolling base 2N+1+i.",
            f"cable_left_ids = {list(cfg.cable_left_ids)}",
            f"cable_right_ids = {list(cfg.cable_right_ids)}",
            f"roll_ids = {list(cfg.roll_ids)}",
            f"cable_model = {cfg.cable_model}  # 2XL430-W250",
            f"roll_model = {cfg.roll_model}  # XC330-T288",
            "",
            "# Direction sign per motor ID (+1 or -1). With +1, increasing ticks reels the cable in and",
            "# increases the roll angle. Unlisted IDs are +1.",
            "[motors.signs]",
            "",
            "# [calibration.zeros] is written by `milr calibrate` (robot straight, planes aligned).",
            "",
        ]
    )
