"""``ebike-viz``: the command line.  Thin: each command parses and calls one function.

Expected problems (bad file, port, config, arguments) end with one line on
stderr and exit code 2; Ctrl-C ends a live session cleanly with its summary.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ebike_viz.config import OVERRIDE_FLAGS, Config, ConfigError, load_config
from firmware_bridge.errors import BridgeError

log = logging.getLogger("ebike_viz")

EXIT_BAD_INPUT = 2


class UsageError(ValueError):
    """A combination of options that does not make sense; the message says what to do."""


def _config_options() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("configuration (every command)")
    g.add_argument("--config", metavar="FILE.toml", help="load the configuration from this TOML file")
    g.add_argument("--mount", metavar="AXES",
                   help="IMU mount as bike forward,left,up chip axes, e.g. +y,-x,+z")
    g.add_argument("--mass", type=float, metavar="KG", help="total mass, bike + rider (kg)")
    g.add_argument("--bike-mass", type=float, metavar="KG", help="bike mass (kg)")
    g.add_argument("--ell", type=float, metavar="M",
                   help="distance from the IMU to the rear axle, ℓ (m)")
    g.add_argument("--assist-ratio", type=float, metavar="ETA",
                   help="mass-compensation ratio η (must stay below bike mass / total mass)")
    g.add_argument("-v", "--verbose", action="store_true", help="log diagnostics to stderr")
    return p


def _viewer_options(p: argparse.ArgumentParser, *, live: bool) -> None:
    g = p.add_argument_group("Rerun output")
    g.add_argument("--no-viewer", action="store_true", help="do not start or connect to a viewer")
    g.add_argument("--connect", metavar="URL",
                   help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy "
                        "(default: spawn a local viewer)")
    g.add_argument("--viewer-port", type=int, default=9876, metavar="PORT",
                   help="port of the spawned viewer (default 9876)")
    g.add_argument("--save", metavar="FILE.rrd", type=Path,
                   help="also write everything to this Rerun file (open it with `rerun FILE.rrd`)")


def build_parser() -> argparse.ArgumentParser:
    common = _config_options()
    parser = argparse.ArgumentParser(
        prog="ebike-viz",
        description="Telemetry, shadow-mode sensor fusion (Huang, Dai, Yeh) and Rerun views for "
                    "torque-sensorless power-assist e-bikes.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    live = sub.add_parser(
        "live", parents=[common], help="connect to a bike (or the simulator) and monitor a ride",
        description="Read the bike's USB serial link, run the observer in shadow mode beside the "
                    "firmware and stream both to the Rerun viewer. Every session is recorded "
                    "(MCAP) unless --no-record. Ctrl-C ends it with a summary.",
    )
    src = live.add_mutually_exclusive_group(required=True)
    src.add_argument("--port", metavar="PORT",
                     help="serial port (/dev/ttyUSB0, COM3), URL (socket://host:port, "
                          "rfc2217://, loop://) or 'auto' for the single likely bike")
    src.add_argument("--simulate", metavar="SCENARIO",
                     help="stream the simulator's SCENARIO (paper, commute, standstill or a TOML "
                          "file) through a pseudo-terminal of this process, as a bike would")
    live.add_argument("--baud", type=int, default=921600, help="baud rate (default 921600)")
    rec = live.add_mutually_exclusive_group()
    rec.add_argument("--record", metavar="DIR", type=Path,
                     help="folder for the session recording (default: the per-user folder, "
                          "see README)")
    rec.add_argument("--no-record", action="store_true", help="do not record this session")
    live.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    live.add_argument("--rate", type=float, default=200, metavar="HZ",
                      help="--simulate: sample rate (default 200)")
    live.add_argument("--seed", type=int, default=0, help="--simulate: random seed")
    _viewer_options(live, live=True)

    replay = sub.add_parser(
        "replay", parents=[common], help="replay a recording or raw capture",
        description="Replay a recording (.mcap) or raw capture (.bin) through the observer to the "
                    "viewer, an .rrd file and/or a CSV table. Paced at real time by default.",
    )
    replay.add_argument("path", type=Path, help="recording (.mcap) or raw capture (.bin)")
    pace = replay.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, default=1.0, metavar="X",
                      help="replay at X times real time (default 1)")
    pace.add_argument("--fast", action="store_true",
                      help="as fast as possible, with a progress bar on stderr")
    replay.add_argument("--csv", type=Path, metavar="FILE.csv",
                        help="write one row per SENSOR sample (estimates, commands, raw signals)")
    _viewer_options(replay, live=False)

    simulate = sub.add_parser(
        "simulate", parents=[common], help="simulate a ride (file, pseudo-terminal or TCP)",
        description="Physical ride simulator with ground truth: writes a raw capture (.bin) or "
                    "recording (.mcap) with a truth CSV beside it, or streams in real time to a "
                    "pseudo-terminal (--pty) or a TCP port on 127.0.0.1 (--tcp).",
    )
    simulate.add_argument("--scenario", default="paper",
                          help="paper, commute, standstill, or a TOML profile file (default paper)")
    simulate.add_argument("--duration", type=float, metavar="S", help="ride length in seconds")
    simulate.add_argument("--rate", type=float, default=200, metavar="HZ",
                          help="sample rate, 50 to 1000 (default 200)")
    simulate.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    out = simulate.add_mutually_exclusive_group(required=True)
    out.add_argument("--out", type=Path, metavar="FILE", help="write FILE.bin or FILE.mcap")
    out.add_argument("--pty", action="store_true", help="stream into a new pseudo-terminal")
    out.add_argument("--tcp", type=int, metavar="PORT", help="serve on TCP PORT (0: any free)")
    simulate.add_argument("--host", default="127.0.0.1",
                          help="--tcp: address to listen on (default 127.0.0.1)")
    simulate.add_argument("--faults", nargs="*", default=[], metavar="FAULT",
                          help="drop=P flip=P garbage[=N] truncate wrap[=S] reboot[=S] "
                               "disconnect[=S] (see docs/simulator.md)")
    simulate.add_argument("--assist", choices=["observer", "truth", "off"], default="observer",
                          help="what the simulated firmware assists from (default observer)")
    simulate.add_argument("--truth", type=Path, metavar="FILE.csv",
                          help="truth CSV path (default: beside --out)")

    sub.add_parser("ports", parents=[common], help="list serial ports and likely bikes",
                   description="List serial ports with VID:PID, serial number and description; "
                               "mark likely bikes (common USB-UART bridges).")

    inspect = sub.add_parser("inspect", parents=[common], help="summarise a recording or capture",
                             description="Frame counts, bad and lost frames, duration, rate, "
                                         "firmware version and LOG messages of a file.")
    inspect.add_argument("path", type=Path)
    inspect.add_argument("--json", action="store_true", help="print exactly one JSON object")

    evaluate = sub.add_parser(
        "evaluate", parents=[common], help="score the observer against a truth CSV",
        description="Run the observer on a recording or capture and print RMS and max error per "
                    "quantity against the simulator's truth CSV.",
    )
    evaluate.add_argument("path", type=Path, help="recording (.mcap) or raw capture (.bin)")
    evaluate.add_argument("--truth", type=Path, required=True, metavar="TRUTH.csv")
    evaluate.add_argument("--skip", type=float, default=5.0, metavar="S",
                          help="seconds of convergence not scored after each start (default 5)")
    evaluate.add_argument("--json", action="store_true", help="print exactly one JSON object")
    return parser


def config_from_args(args: argparse.Namespace) -> Config:
    overrides: dict[str, dict[str, Any]] = {}
    for flag, (section, key) in OVERRIDE_FLAGS.items():
        value = getattr(args, flag, None)
        if value is not None:
            overrides.setdefault(section, {})[key] = value
    return load_config(args.config, overrides)


def _viewer_target(args: argparse.Namespace):
    from ebike_viz.sinks.rerun_sink import ViewerTarget

    if args.no_viewer:
        return None
    if args.connect:
        return ViewerTarget(url=args.connect)
    return ViewerTarget(spawn=True, port=args.viewer_port)


def _say(text: str) -> None:
    print(f"ebike-viz: {text}", file=sys.stderr, flush=True)


def cmd_live(args: argparse.Namespace, config: Config) -> int:
    from ebike_viz.app import run_live

    if args.duration is not None and args.duration <= 0:
        raise UsageError("--duration must be a positive number of seconds")
    record_dir = None if args.no_record else args.record
    return run_live(
        port=args.port, simulate=args.simulate, baud=args.baud, config=config,
        viewer=_viewer_target(args), save=args.save, record=not args.no_record,
        record_dir=record_dir, duration_s=args.duration, rate_hz=args.rate, seed=args.seed,
        say=_say,
    )


def cmd_replay(args: argparse.Namespace, config: Config) -> int:
    from ebike_viz.app import run_replay

    if not args.fast and not args.speed > 0:
        raise UsageError("--speed must be a positive factor, e.g. --speed 4")
    return run_replay(
        args.path, config=config, speed=None if args.fast else args.speed,
        viewer=_viewer_target(args), save=args.save, csv=args.csv, say=_say,
    )


def cmd_simulate(args: argparse.Namespace, config: Config) -> int:
    from ebike_viz.sim.command import run_simulate

    return run_simulate(
        args.scenario, duration_s=args.duration, rate_hz=args.rate, seed=args.seed,
        out=args.out, pty=args.pty, tcp_port=args.tcp, tcp_host=args.host, faults=args.faults,
        config=config, assist_mode=args.assist, truth=args.truth,
    )


def cmd_ports(args: argparse.Namespace, config: Config) -> int:
    from firmware_bridge.ports import ports_report

    print(ports_report())
    return 0


def cmd_inspect(args: argparse.Namespace, config: Config) -> int:
    from firmware_bridge.summary import inspect_path

    result = inspect_path(args.path)
    print(result.to_json() if args.json else result.table())
    problem = result.problem
    if problem:
        _say(problem)
        return EXIT_BAD_INPUT
    if result.damage:  # a recording cut short (kill -9, power cut): readable up to there
        _say(f"note: {result.path.name} is {result.integrity}: {result.damage}; "
             "everything before it is intact")
    return 0


def cmd_evaluate(args: argparse.Namespace, config: Config) -> int:
    from ebike_viz.evaluate import run_evaluate

    return run_evaluate(args.path, args.truth, config=config, skip_s=args.skip,
                        as_json=args.json)


COMMANDS = {
    "live": cmd_live, "replay": cmd_replay, "simulate": cmd_simulate, "ports": cmd_ports,
    "inspect": cmd_inspect, "evaluate": cmd_evaluate,
}


def _expected_errors() -> tuple[type[BaseException], ...]:
    """Errors that mean bad input, not a bug.  A command's own errors can only have been
    raised if its module was imported, so nothing is imported here just to catch them."""
    errors: list[type[BaseException]] = [BridgeError, ConfigError, UsageError]
    for module, name in (("ebike_viz.sim.errors", "SimulationError"),
                         ("ebike_viz.evaluate", "EvaluationError")):
        if module in sys.modules:
            errors.append(getattr(sys.modules[module], name))
    return tuple(errors)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="ebike-viz: %(levelname)s %(name)s: %(message)s")
    try:
        config = config_from_args(args)
        return COMMANDS[args.command](args, config)
    except _expected_errors() as exc:
        _say(f"error: {exc}")
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        _say("interrupted")
        return 130
    except BrokenPipeError:  # `ebike-viz inspect x | head`
        return 0


def install_stop_handler(stop: threading.Event) -> None:
    """First Ctrl-C asks the session to end cleanly; a second one interrupts."""
    if threading.current_thread() is not threading.main_thread():
        return

    def handler(signum: int, frame: object) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        _say("stopping (Ctrl-C again to abort) ...")
        stop.set()

    signal.signal(signal.SIGINT, handler)
    if hasattr(signal, "SIGTERM"):
        signal.signal(signal.SIGTERM, handler)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
