"""Command line: ``gcs run [--config FILE] [--<section>-<option> VALUE ...]``, ``gcs config`` and
``gcs view RUN_LOG`` (the operator's view of a recorded run, docs/WEB.md).

Every configuration option is a flag named after its section and option (``--planner-kind standoff``,
``--link-listen 127.0.0.1:14550,127.0.0.1:14551``, ``--mqtt-enabled true``); a few common ones also
have short aliases (``--planner``, ``--run-log``, ``--tlog``, ``--sysids``). Lists are comma-separated.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gcs.config import SECTIONS, GcsConfig, coerce, field_types, load_config
from gcs.errors import ConfigError, GcsError
from gcs.recorder import JsonLogFormatter
from mavlink_io import AddressError
from planner.blas import use_single_thread_blas

__all__ = ["build_parser", "config_from_args", "main", "parse_web_address"]

_ALIASES = {
    "planner-kind": ["--planner"],
    "recorder-run-log": ["--run-log"],
    "recorder-tlog": ["--tlog"],
    "engagement-sysids": ["--sysids"],
    "recorder-log-level": ["--log-level"],
}


def _type_label(kind: Any) -> str:
    if typing.get_origin(kind) is tuple:
        return f"{typing.get_args(kind)[0].__name__},..."
    return str(getattr(kind, "__name__", kind))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gcs", description="Cooperative target-tracking ground control daemon"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    commands = (
        ("run", "run the daemon"),
        ("config", "print the effective configuration as TOML (gcs run --config reads it back)"),
    )
    for name, help_text in commands:
        p = sub.add_parser(name, help=help_text)
        p.add_argument("--config", help="TOML configuration file")
        p.add_argument("--web", metavar="HOST:PORT", default=None,
                       help="serve the operator's live view here (sets [web] enabled, bind and port)")
        defaults = GcsConfig()
        for section, section_type in SECTIONS.items():
            group = p.add_argument_group(f"[{section}]")
            for option, kind in field_types(section_type).items():
                flag = f"{section}-{option.replace('_', '-')}"
                default = getattr(getattr(defaults, section), option)
                group.add_argument(
                    f"--{flag}",
                    *_ALIASES.get(flag, []),
                    dest=f"{section}.{option}",
                    metavar=_type_label(kind).upper(),
                    default=None,
                    help=f"(default: {default!r})",
                )
    view = sub.add_parser("view", help="serve the operator's view of a recorded run log")
    view.add_argument("run_log", metavar="RUN_LOG", help="the daemon's run log (JSON Lines)")
    view.add_argument("--web", metavar="HOST:PORT", default="127.0.0.1:8080",
                      help="where to serve it (default: %(default)s)")
    return parser


def parse_web_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:8080`` for IPv6) as (host, port); ConfigError when malformed."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not (sep and host and port.isdigit() and 0 <= int(port) <= 65535):
        raise ConfigError(f"--web: {text!r} is not HOST:PORT")
    return host, int(port)


def config_from_args(args: argparse.Namespace) -> GcsConfig:
    overrides: dict[str, dict[str, Any]] = {}
    for section, section_type in SECTIONS.items():
        kinds = field_types(section_type)
        for option, kind in kinds.items():
            value = getattr(args, f"{section}.{option}", None)
            if value is not None:
                overrides.setdefault(section, {})[option] = coerce(value, kind, f"--{section}-{option}")
    if getattr(args, "web", None):
        host, port = parse_web_address(args.web)
        overrides.setdefault("web", {}).update({"enabled": True, "bind": host, "port": port})
    return load_config(args.config, overrides)


def _setup_logging(level: str, as_json: bool) -> None:
    handler = logging.StreamHandler(sys.stderr)
    if as_json:
        handler.setFormatter(JsonLogFormatter())
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)


def _view(args: argparse.Namespace) -> int:
    from gcs.web.replay import read_replay, serve_replay

    try:
        host, port = parse_web_address(args.web)
        doc = read_replay(args.run_log)
    except ConfigError as exc:
        print(f"gcs: {exc}", file=sys.stderr)
        return 2
    _setup_logging("WARNING", False)
    try:
        asyncio.run(serve_replay(doc, Path(args.run_log).name, host, port))
    except KeyboardInterrupt:
        return 0
    except OSError as exc:
        print(f"gcs: cannot serve the view: {exc}", file=sys.stderr)
        return 1
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "view":
        return _view(args)
    try:
        config = config_from_args(args)
    except ConfigError as exc:
        print(f"gcs: configuration error: {exc}", file=sys.stderr)
        return 2
    if args.command == "config":
        print(config.as_toml(), end="")
        return 0
    use_single_thread_blas()  # the daemon's planner worker inherits it
    _setup_logging(config.recorder.log_level, config.recorder.log_json)
    from gcs.daemon import Daemon

    try:
        asyncio.run(Daemon(config).run(install_signal_handlers=True))
    except AddressError as exc:  # a port in use, an address not of this host: one line, not a traceback
        print(f"gcs: cannot start: {exc}", file=sys.stderr)
        return 2
    except GcsError as exc:
        logging.getLogger("gcs").error("%s", exc)
        return 1
    except OSError as exc:
        logging.getLogger("gcs").error("cannot start: %s", exc)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
