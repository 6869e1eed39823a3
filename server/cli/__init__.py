"""`milr`: the console's command line (serve, emulate, scan, calibrate; trial, report, replay in
``server.cli.trial``; sweep in ``server.cli.sweep``).

Each subcommand parses its flags here and hands them to the module that owns the work,
imported lazily so `milr scan` does not pay for FastAPI or viser. `serve` layers its flags
over the robot TOML through `server.settings` and passes the resulting `Settings` on.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from hardware.control_table import BAUD_RATES
from hardware.emulator.core import REALTIME_PRIORITY as EMULATOR_REALTIME_PRIORITY
from server.cli.flags import add_sim_flags, bounded_float, bounded_int, setting_arg, sim_flags

DEFAULT_BAUD = 1_000_000

# The numeric flags of `milr serve` that are settings are checked by the settings layer itself
# (server.settings.check_setting): a flag and the same key in the robot TOML get one check and one message.
_rate = setting_arg("controller.rate_hz")
_deadman_s = setting_arg("controller.deadman_s")
_scene_fps = setting_arg("server.scene_fps")

# `milr emulate` (a test tool, but its flags are input like any other).
_motor_id = bounded_int(0, 252, why="a Protocol 2.0 motor ID; 253 is reserved and 254 is the broadcast ID")
_corrupt_every = bounded_int(0, 1_000_000, why="0 off, else one reply in K")
_latency_ms = bounded_float(0.0, 1000.0, unit="ms", why="a reply later than the host's deadline, a few ms, "
                            "is a timeout already; a second is past every deadline")
_emulator_priority = bounded_int(0, 99, why="SCHED_FIFO priorities are 1..99; 0 leaves it time-shared")


def _number(text: str, kind: type[int] | type[float]) -> int | float:
    try:
        return kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected {'an integer' if kind is int else 'a number'}, got {text!r}"
        ) from None


# argparse turns an ArgumentTypeError into "argument --flag: <message>" and exit status 2.
def _port(text: str) -> int:
    port = int(_number(text, int))
    if not 1 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"must be in 1..65535, got {port}")
    return port


def _data_dir(text: str) -> Path:
    path = Path(text)
    if not text.strip():
        raise argparse.ArgumentTypeError("must be a directory path, got an empty string")
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"must be a directory, got {text!r}, which is a file")
    return path


def _baud(text: str) -> int:
    baud = int(_number(text, int))
    if baud not in BAUD_RATES.values():
        rates = ", ".join(str(r) for r in BAUD_RATES.values())
        raise argparse.ArgumentTypeError(f"must be one of the Dynamixel rates {rates}, got {baud}")
    return baud


def _serve(args: argparse.Namespace) -> int:
    from server.settings import format_settings, load_settings

    flags = {
        "backend": args.backend,
        "device": args.device,
        "config_path": args.config,
        "bus.baud": args.baud,
        "server.host": args.host,
        "server.port": args.port,
        "server.headless": args.headless,
        "server.data_dir": args.data_dir,
        "server.foxglove_port": args.foxglove_port,
        "server.scene_fps": args.scene_fps,
        "server.scene_shadows": args.scene_shadows,
        "controller.rate_hz": args.rate,
        "controller.deadman_s": args.deadman_s,
        **sim_flags(args),
    }
    try:
        settings = load_settings(flags=flags)
    except ValueError as exc:  # ConfigError is a ValueError
        print(f"milr serve: {exc}", file=sys.stderr)
        return 2
    if args.print_config:
        print(format_settings(settings))
        return 0
    from server.app import serve

    return serve(settings)


def _emulate(args: argparse.Namespace) -> int:
    from hardware.emulator.cli import run_emulator

    return run_emulator(
        baud=args.baud,
        config_path=args.config,
        drop_motor=args.drop_motor,
        corrupt_crc_every=args.corrupt_crc_every,
        overload_motor=args.overload_motor,
        latency_ms=args.latency_ms,
        no_pacing=args.no_pacing,
        realtime_priority=args.realtime_priority,
        freeze_heap=True,
    )


def _scan(args: argparse.Namespace) -> int:
    from hardware.tools import scan

    return scan(device=args.device, baud=args.baud)


def _calibrate(args: argparse.Namespace) -> int:
    from hardware.calibration import calibrate

    return calibrate(device=args.device, baud=args.baud, config_path=args.config)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="milr", description="Morphing MILR console")
    sub = parser.add_subparsers(dest="command", required=True)

    # No defaults here: a flag given overrides the robot TOML, one left out lets the file (or the
    # settings' own default) decide. server.settings owns every default; --print-config shows them.
    serve = sub.add_parser("serve", help="run the console (emulated robot by default)")
    serve.add_argument("--backend", choices=("emulator", "dynamixel", "sim"), default=None,
                       help="emulator (default), dynamixel (a U2D2), or sim (the MuJoCo twin: "
                            "pip install 'morphing-milr[sim]')")
    serve.add_argument("--device", default=None, help="serial device of the U2D2 (dynamixel backend)")
    serve.add_argument("--baud", type=_baud, default=None, help="bus baud rate, bits/s")
    serve.add_argument("--host", default=None, help="bind address; non-loopback requires the token")
    serve.add_argument("--port", type=_port, default=None, help="HTTP port")
    serve.add_argument("--rate", type=_rate, default=None, help="gait loop rate, Hz (1..500)")
    serve.add_argument("--headless", action=argparse.BooleanOptionalAction, default=None,
                       help="API only, no 3D scene")
    serve.add_argument("--config", type=Path, default=None, help="robot config TOML")
    serve.add_argument("--deadman-s", type=_deadman_s, default=None,
                       help="heartbeat timeout, s (0.05..60); 0 turns the deadman off")
    serve.add_argument("--data-dir", type=_data_dir, default=None,
                       help="where trials are recorded, one folder each (default ./trials)")
    serve.add_argument("--foxglove-port", type=_port, default=None,
                       help="also stream live to the Foxglove app on this WebSocket port (read-only; "
                            "loopback unless the token is on); off by default")
    serve.add_argument("--scene-fps", type=_scene_fps, default=None,
                       help="most frames a second the 3D scene draws, 1..60 (default 30); lower it for "
                            "many viewers on a small machine")
    serve.add_argument("--scene-shadows", action=argparse.BooleanOptionalAction, default=None,
                       help="the 3D view's sun casts shadows (default on); off, a viewer without a GPU "
                            "draws the view in half the CPU")
    add_sim_flags(serve)
    serve.add_argument("--print-config", action="store_true",
                       help="print every effective setting and where it came from, then exit")
    serve.set_defaults(func=_serve)

    emulate = sub.add_parser("emulate", help="run the Protocol 2.0 servo emulator on a pty")
    emulate.add_argument("--baud", type=_baud, default=DEFAULT_BAUD)
    emulate.add_argument("--config", type=Path, help="robot config TOML (motor ID plan)")
    emulate.add_argument("--drop-motor", type=_motor_id, action="append", default=[], metavar="ID",
                         help="never answer for this motor ID (repeatable)")
    emulate.add_argument("--corrupt-crc-every", type=_corrupt_every, default=0, metavar="K",
                         help="corrupt the CRC of every K-th reply")
    emulate.add_argument("--overload-motor", type=_motor_id, action="append", default=[], metavar="ID",
                         help="raise the overload error bit on this motor (repeatable)")
    emulate.add_argument("--latency-ms", type=_latency_ms, default=0.0,
                         help="extra delay before each reply, ms (0..1000)")
    emulate.add_argument("--no-pacing", action="store_true", help="reply at once instead of at wire speed")
    emulate.add_argument("--realtime-priority", type=_emulator_priority, default=EMULATOR_REALTIME_PRIORITY,
                         metavar="P",
                         help=f"SCHED_FIFO priority of the paced wire thread, 1..99; 0: time-shared (default "
                              f"{EMULATOR_REALTIME_PRIORITY}; needs CAP_SYS_NICE or an rtprio limit)")
    emulate.set_defaults(func=_emulate)

    scan = sub.add_parser("scan", help="list the servos that answer on a bus")
    scan.add_argument("--device", required=True)
    scan.add_argument("--baud", type=_baud, default=DEFAULT_BAUD)
    scan.set_defaults(func=_scan)

    calibrate = sub.add_parser(
        "calibrate", help="store present positions as zeros (robot straight, planes aligned)"
    )
    calibrate.add_argument("--device", required=True)
    calibrate.add_argument("--baud", type=_baud, default=DEFAULT_BAUD)
    calibrate.add_argument("--config", type=Path, required=True)
    calibrate.set_defaults(func=_calibrate)

    from server.cli.trial import add_parsers  # trial, report, replay (their work is imported lazily)

    add_parsers(sub, port_type=_port)
    from server.cli.sweep import add_parser as add_sweep  # sweep (its work is imported lazily)

    add_sweep(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
