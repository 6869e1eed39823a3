"""`milr`: the console's command line (serve, emulate, scan, calibrate).

Each subcommand parses its flags here and hands keyword arguments to the module that
owns the work, imported lazily so `milr scan` does not pay for FastAPI or viser.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

DEFAULT_BAUD = 1_000_000


def _serve(args: argparse.Namespace) -> int:
    from server.main import serve

    return serve(
        backend=args.backend,
        device=args.device,
        baud=args.baud,
        host=args.host,
        port=args.port,
        rate_hz=args.rate,
        headless=args.headless,
        config_path=args.config,
        deadman_s=args.deadman_s,
    )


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

    serve = sub.add_parser("serve", help="run the console (emulated robot by default)")
    serve.add_argument("--backend", choices=("emulator", "dynamixel"), default="emulator")
    serve.add_argument("--device", help="serial device of the U2D2 (dynamixel backend)")
    serve.add_argument("--baud", type=int, default=DEFAULT_BAUD)
    serve.add_argument("--host", default="127.0.0.1", help="bind address; non-loopback requires the token")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--rate", type=float, default=100.0, help="gait loop rate, Hz")
    serve.add_argument("--headless", action="store_true", help="API only, no 3D scene")
    serve.add_argument("--config", type=Path, help="robot config TOML")
    serve.add_argument(
        "--deadman-s", type=float, default=0.5, help="heartbeat timeout, s; 0 turns the deadman off"
    )
    serve.set_defaults(func=_serve)

    emulate = sub.add_parser("emulate", help="run the Protocol 2.0 servo emulator on a pty")
    emulate.add_argument("--baud", type=int, default=DEFAULT_BAUD)
    emulate.add_argument("--config", type=Path, help="robot config TOML (motor ID plan)")
    emulate.add_argument("--drop-motor", type=int, action="append", default=[], metavar="ID",
                         help="never answer for this motor ID (repeatable)")
    emulate.add_argument("--corrupt-crc-every", type=int, default=0, metavar="K",
                         help="corrupt the CRC of every K-th reply")
    emulate.add_argument("--overload-motor", type=int, action="append", default=[], metavar="ID",
                         help="raise the overload error bit on this motor (repeatable)")
    emulate.add_argument("--latency-ms", type=float, default=0.0, help="extra delay before each reply")
    emulate.add_argument("--no-pacing", action="store_true", help="reply at once instead of at wire speed")
    emulate.set_defaults(func=_emulate)

    scan = sub.add_parser("scan", help="list the servos that answer on a bus")
    scan.add_argument("--device", required=True)
    scan.add_argument("--baud", type=int, default=DEFAULT_BAUD)
    scan.set_defaults(func=_scan)

    calibrate = sub.add_parser(
        "calibrate", help="store present positions as zeros (robot straight, planes aligned)"
    )
    calibrate.add_argument("--device", required=True)
    calibrate.add_argument("--baud", type=int, default=DEFAULT_BAUD)
    calibrate.add_argument("--config", type=Path, required=True)
    calibrate.set_defaults(func=_calibrate)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
