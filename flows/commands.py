"""The command table of ``tsc-pipeline``: :class:`Command`, :func:`register`, the exit
statuses and the options every command shares.

A leaf of ``flows`` (imports nothing of the project), so that the modules that define
commands (:mod:`flows.cli`, :mod:`reports.cli`) register them here without importing each
other.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

EXIT_OK = 0
EXIT_FILES_FAILED = 1  # the run finished but some files could not be processed (I/O errors)
EXIT_RUN_FAILED = 2  # the run itself failed (bad arguments, busy warehouse, a crash)


@dataclass(frozen=True)
class Command:
    """One subcommand: its name, one-line help, argument setup and entry point."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


COMMANDS: dict[str, Command] = {}


def register(command: Command) -> Command:
    """Add ``command`` to :data:`COMMANDS` (a later registration of the same name wins)."""
    COMMANDS[command.name] = command
    return command


class CliError(Exception):
    """A problem the user can fix; printed without a traceback, exit status 2."""


def default_data_root() -> str:
    """``$TSC_DATA`` when set, else ``./data``."""
    return os.environ.get("TSC_DATA") or "data"


def add_data_option(p: argparse.ArgumentParser) -> None:
    """``--data DIR``, the data root every command works on."""
    p.add_argument("--data", default=None, metavar="DIR",
                   help="data root (default: $TSC_DATA, else ./data)")


def data_root(args: argparse.Namespace) -> Path:
    """The data root of parsed arguments: ``--data``, else :func:`default_data_root`."""
    return Path(args.data or default_data_root())
