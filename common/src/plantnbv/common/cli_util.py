"""Command-line plumbing shared by every console script: logging, config files, session flags."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
import tempfile
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from plantnbv.common.errors import ConfigError, PlantNBVError
from plantnbv.common.session import add_session_args

C = TypeVar("C")


def add_common_args(
    parser: argparse.ArgumentParser, session: bool = True, default_mode: str = "peer"
) -> None:
    """``--log-level``, ``--cell`` and (optionally) the Zenoh session flags.

    Args:
        parser: the parser to extend.
        session: add the Zenoh session flags too.
        default_mode: the session mode without ``--mode`` (shown in ``--help``).
    """
    add_log_level_arg(parser)
    parser.add_argument(
        "--cell",
        default="default",
        help="cell prefix of every key: plantnbv/<cell>/... (default: default)",
    )
    if session:
        add_session_args(parser, default_mode=default_mode)


def add_log_level_arg(parser: argparse.ArgumentParser, default: str = "info") -> None:
    """``--log-level`` (debug, info, warning, error)."""
    parser.add_argument(
        "--log-level",
        default=default,
        choices=["debug", "info", "warning", "error"],
        help=f"logging level (default: {default})",
    )


def add_filled_subparser(
    subparsers: argparse._SubParsersAction[argparse.ArgumentParser],
    name: str,
    help: str,
    doc: str | None,
    fill: Callable[[argparse.ArgumentParser], None],
) -> argparse.ArgumentParser:
    """Add subcommand ``name`` to ``subparsers`` and give it its options with ``fill(parser)``.

    Args:
        subparsers: the umbrella CLI's subparsers.
        name: the subcommand.
        help: its one-line help in the umbrella's command list.
        doc: the command module's docstring; its first line is the description.
        fill: adds the command's options to a parser.

    Returns:
        The new subparser.
    """
    description = (doc or name).splitlines()[0]
    p = subparsers.add_parser(name, help=help, description=description)
    fill(p)
    return p


def add_session_subparser(
    subparsers: argparse._SubParsersAction[argparse.ArgumentParser],
    name: str,
    help: str,
    description: str,
) -> argparse.ArgumentParser:
    """Add subcommand ``name`` that reads one recorded session (positional ``SESSION.mcap``).

    Returns:
        The new subparser, for the command's other options.
    """
    p = subparsers.add_parser(name, help=help, description=description)
    p.add_argument("session", metavar="SESSION.mcap")
    return p


def setup_logging(level: str = "info") -> None:
    """Log to stderr with a compact, timestamped format."""
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(levelname).1s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
        stream=sys.stderr,
        force=True,
    )


def read_table_file(path: str | Path, what: str = "config") -> dict[str, Any]:
    """Read a TOML (``.toml`` or any other suffix) or JSON (``.json``) file holding a table.

    Args:
        path: the file.
        what: what the file is, for the error messages ("config", "scene", "camera", ...).

    Raises:
        ConfigError: missing or unreadable file, a parse error, or no table at the top level.
    """
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{what} file {str(p)!r} does not exist")
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read {what} file {str(p)!r}: {exc}") from None
    try:
        data = json.loads(text) if p.suffix.lower() == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{what} file {str(p)!r} is not valid (does not parse): {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{what} file {str(p)!r} must hold a table/object at the top level")
    return data


def read_suffixed_table_file(path: str | Path, what: str, error: type[Exception]) -> dict[str, Any]:
    """:func:`read_table_file` for a file that must be named ``.toml`` or ``.json``.

    Raises:
        error: a wrong suffix, or what :func:`read_table_file` raises (same message).
    """
    p = Path(path)
    if p.suffix.lower() not in (".toml", ".json"):
        raise error(f"{what} file {p}: expected a .toml or .json suffix")
    try:
        return read_table_file(p, what)
    except ConfigError as exc:
        raise error(str(exc)) from exc


def load_config_file(path: str | Path | None) -> dict[str, Any]:
    """Read a TOML or JSON config file into a dict (empty when ``path`` is None)."""
    return {} if path is None else read_table_file(path, "config")


def check_known_keys(cls: type[Any], data: dict[str, Any], what: str | None = None) -> None:
    """Reject keys of ``data`` that are not fields of the dataclass ``cls``.

    Raises:
        ConfigError: naming the unknown keys and the known ones.
    """
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{what or cls.__name__}: unknown keys {unknown}; known: {sorted(names)}")


def build_config(cls: type[C], data: dict[str, Any] | None = None, **overrides: Any) -> C:
    """Instantiate a config dataclass from a dict plus non-None overrides, rejecting unknown keys."""
    merged = dict(data or {})
    check_known_keys(cls, merged)
    merged.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return cls(**merged)
    except TypeError as exc:
        raise ConfigError(f"{cls.__name__}: {exc}") from None


def config_from_args(cls: type[C], ns: argparse.Namespace, **fields: Any) -> C:
    """A config dataclass from parsed arguments: each field from the argument of the same name.

    Args:
        cls: the config dataclass.
        ns: the parsed arguments (their ``dest`` names are the config's field names).
        fields: values that replace or supply fields (converted or derived arguments).
    """
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    kw = {name: getattr(ns, name) for name in names if hasattr(ns, name)}
    return cls(**(kw | fields))


#: one numeric option: (flag, type, default, dest, metavar, help)
ValueOption = tuple[str, type, Any, str, str, str]


def add_value_args(parser: argparse.ArgumentParser, options: list[ValueOption]) -> None:
    """Numeric options from a table; each ``dest`` names the config field it sets."""
    for flag, kind, default, dest, metavar, help_text in options:
        parser.add_argument(
            flag, type=kind, default=default, dest=dest, metavar=metavar, help=help_text
        )


def add_key_filter_args(
    parser: argparse.ArgumentParser, keys_help: str, exclude_help: str, keys_default: Any = None
) -> None:
    """Repeatable ``--keys`` and ``--exclude`` key expressions (recorder and player)."""
    parser.add_argument(
        "--keys", action="append", default=keys_default, metavar="KEYEXPR", help=keys_help
    )
    parser.add_argument(
        "--exclude", action="append", default=[], metavar="KEYEXPR", help=exclude_help
    )


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """A JSON-able dict of a config dataclass (tuples → lists)."""
    out: dict[str, Any] = json.loads(
        json.dumps(
            dataclasses.asdict(cfg), default=lambda o: getattr(o, "tolist", lambda: str(o))()
        )
    )
    return out


def run_main(fn: Callable[..., int], *args: Any, **kwargs: Any) -> int:
    """Run a CLI body, turning plantnbv errors into one clear line and exit code 2."""
    try:
        rc = fn(*args, **kwargs)
        return 0 if rc is None else int(rc)
    except PlantNBVError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # output piped into e.g. `head`, which closed early
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def check_writable_dir(
    directory: str | Path, what: str, error: type[Exception] = ConfigError
) -> None:
    """Create ``directory`` if needed and check that a file can be written in it, so that a
    command fails before its work rather than after it.

    Args:
        directory: the output directory.
        what: the option that named it (for the message).
        error: the exception class to raise.

    Raises:
        error: it cannot be created or written.
    """
    d = Path(directory)
    try:
        d.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=d, prefix=".plantnbv-write-test-"):
            pass
    except OSError as exc:
        raise error(f"{what}: cannot write in {str(d)!r}: {exc}") from None
