"""`milr calibrate`: store each motor's present position as its zero, robot straight and planes aligned."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import TextIO

from hardware.config import ConfigError, load_config, save_calibration
from hardware.errors import HardwareError
from hardware.robot import make_bus
from hardware.tools import EXIT_USAGE, check_port_args

TOOL_MARGIN_MS = 50.0
"""Deadline slack of this one-shot tool, ms: nothing here is real-time, so a busy host is no fault."""
TOOL_RETRIES = 3


def read_zeros(*, device: str, baud: int, config_path: Path) -> dict[int, int]:
    """Configure the bus (torque off, extended position mode) and read every Present Position."""
    config = load_config(config_path, calibration=False)
    b = config.bus
    relaxed = dataclasses.replace(b, timeout_margin_ms=max(b.timeout_margin_ms, TOOL_MARGIN_MS),
                                  retries=max(b.retries, TOOL_RETRIES))
    bus = make_bus(dataclasses.replace(config, bus=relaxed), device=device, baud=baud)
    bus.open()
    try:
        bus.check_models()
        bus.configure()  # torque off: the robot stays limp while it is laid straight
        return {mid: s.position for mid, s in bus.read_state().items()}
    finally:
        bus.close()


def calibrate(*, device: str, baud: int, config_path: Path, out: TextIO | None = None,
              err: TextIO | None = None) -> int:
    """Write ``[calibration.zeros]`` into ``config_path`` (created from the defaults if missing)."""
    out = out or sys.stdout
    err = err or sys.stderr
    if not check_port_args(prog="milr calibrate", device=device, baud=baud, err=err):
        return EXIT_USAGE
    config_path = Path(config_path)
    try:
        zeros = read_zeros(device=device, baud=baud, config_path=config_path)
        config = save_calibration(config_path, zeros)
    except ConfigError as exc:
        print(f"milr calibrate: error: {exc}", file=err)
        return EXIT_USAGE
    except HardwareError as exc:
        print(f"milr calibrate: error: {exc}", file=err)
        return 1
    labels = ", ".join(f"{mid}={zeros[mid]}" for mid in config.all_ids)
    print(f"calibrated {len(zeros)} motors; zeros stored in {config_path}: {labels}", file=out)
    return 0
