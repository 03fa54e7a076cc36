"""Command-line plumbing shared by every console script: logging, config files, session flags."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import tomllib
from pathlib import Path
from typing import Any, TypeVar

from plantnbv.common.errors import ConfigError, PlantNBVError
from plantnbv.common.session import add_session_args

C = TypeVar("C")


def add_common_args(parser: argparse.ArgumentParser, session: bool = True) -> None:
    """``--log-level``, ``--cell`` and (optionally) the Zenoh session flags."""
    parser.add_argument(
        "--log-level",
        default="info",
        choices=["debug", "info", "warning", "error"],
        help="logging level (default: info)",
    )
    parser.add_argument(
        "--cell",
        default="default",
        help="cell prefix of every key: plantnbv/<cell>/... (default: default)",
    )
    if session:
        add_session_args(parser)


def setup_logging(level: str = "info") -> None:
    """Log to stderr with a compact, timestamped format."""
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname).1s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
        stream=sys.stderr,
        force=True,
    )


def load_config_file(path: str | Path | None) -> dict[str, Any]:
    """Read a TOML or JSON config file into a dict (empty when ``path`` is None)."""
    if path is None:
        return {}
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"config file {str(p)!r} does not exist")
    try:
        if p.suffix.lower() == ".json":
            data = json.loads(p.read_text())
        else:
            data = tomllib.loads(p.read_text())
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"config file {str(p)!r} is not valid: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {str(p)!r} must hold a table/object")
    return data


def build_config(cls: type[C], data: dict[str, Any] | None = None, **overrides: Any) -> C:
    """Instantiate a config dataclass from a dict plus non-None overrides, rejecting unknown keys."""
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    merged = dict(data or {})
    unknown = sorted(set(merged) - names)
    if unknown:
        raise ConfigError(f"{cls.__name__}: unknown config keys {unknown}; known: {sorted(names)}")
    merged.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return cls(**merged)
    except TypeError as exc:
        raise ConfigError(f"{cls.__name__}: {exc}") from None


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """A JSON-able dict of a config dataclass (tuples → lists)."""
    return json.loads(
        json.dumps(
            dataclasses.asdict(cfg), default=lambda o: getattr(o, "tolist", lambda: str(o))()
        )
    )


def run_main(fn, *args, **kwargs) -> int:
    """Run a CLI body, turning plantnbv errors into one clear line and exit code 2."""
    try:
        rc = fn(*args, **kwargs)
        return 0 if rc is None else int(rc)
    except PlantNBVError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
