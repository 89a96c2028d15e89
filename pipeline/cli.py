"""``python -m pipeline VERB ...``: the command line of the pipeline.

Each group of verbs lives in ``pipeline.commands.<group>`` and adds its parsers through
``register(subparsers)``; a parser's ``func`` receives the parsed arguments and returns
an exit code. Bad input surfaces as :class:`PipelineError` and is printed as one line.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading

from .core import PipelineError

COMMAND_GROUPS = ("motion", "render", "actor", "learn", "capture", "demo")


class _Parser(argparse.ArgumentParser):
    """A bad command line is one ``error:`` line like every other refusal (the Blender
    add-on shows the last such line to the user), pointing at ``--help``."""

    def error(self, message):
        self.exit(2, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="python -m pipeline",
        description="Markerless motion capture: motion files, actors, cameras, "
        "training renders, the silhouette manifold and capture.",
    )
    subparsers = parser.add_subparsers(dest="verb", metavar="VERB")
    subparsers.required = True
    for group in COMMAND_GROUPS:
        module = importlib.import_module(f".commands.{group}", __package__)
        module.register(subparsers)
    return parser


def _terminated(signum, frame):
    raise KeyboardInterrupt


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # SIGTERM (the Blender add-on's Esc, a job manager) stops a verb as Ctrl-C does: its
    # temporary outputs are removed and its worker processes ended on the way out (a
    # caller in another thread keeps its own handling: only the main thread may set it)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminated)
    try:
        return int(args.func(args) or 0)
    except PipelineError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except FileNotFoundError as exc:
        print(f"error: {exc.filename or exc}: no such file", file=sys.stderr)
        return 2
    except IsADirectoryError as exc:
        print(f"error: {exc.filename or exc}: is a directory, expected a file", file=sys.stderr)
        return 2
    except PermissionError as exc:
        print(f"error: {exc.filename or exc}: permission denied", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
