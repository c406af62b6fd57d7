"""Command line: ``gcs run [--config FILE] [--<section>-<option> VALUE ...]`` and ``gcs config``.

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
from typing import Any

from gcs.config import SECTIONS, GcsConfig, coerce, field_types, load_config
from gcs.errors import ConfigError, GcsError
from gcs.recorder import JsonLogFormatter
from planner.blas import use_single_thread_blas

__all__ = ["build_parser", "config_from_args", "main"]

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
    return parser


def config_from_args(args: argparse.Namespace) -> GcsConfig:
    overrides: dict[str, dict[str, Any]] = {}
    for section, section_type in SECTIONS.items():
        kinds = field_types(section_type)
        for option, kind in kinds.items():
            value = getattr(args, f"{section}.{option}", None)
            if value is not None:
                overrides.setdefault(section, {})[option] = coerce(value, kind, f"--{section}-{option}")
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


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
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
    except GcsError as exc:
        logging.getLogger("gcs").error("%s", exc)
        return 1
    except OSError as exc:
        logging.getLogger("gcs").error("cannot start: %s", exc)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
