"""The ``lkbench`` command line: parse arguments, call the library, print.

Exit codes: 0 success, 2 bad input (a message, never a traceback), 1 an internal failure.

Each command's options and handler live in a module of this package, one per group of commands
(:data:`COMMANDS` says which); :func:`main` imports only the module of the command given, so that
``lkbench scenarios``, ``validate``, ``methods`` or any ``--help`` start without torch, and a module
imports its training code (torch) only once its input is checked. :func:`main` alone turns the
input errors (:mod:`lkbench.errors`) into one line and exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Collection, Sequence

from lkbench.errors import InputError, InputProblems
from lkbench.stopping import sigterm_interrupts

__all__ = ["COMMANDS", "build_parser", "main"]

COMMANDS: dict[str, tuple[str, str]] = {
    "scenario": ("scenario", "validate or preview scenario files"),
    "scenarios": ("scenario", "list the shipped scenarios"),
    "drive": ("drive", "drive with a non-learning controller and report the metrics"),
    "methods": ("methods", "list the methods `run` accepts"),
    "run": ("run", "train a method, save it, evaluate it: writes a run folder"),
    "eval": ("run", "re-evaluate a finished run (on its scenario or another), or evaluate an outside policy"),
    "agents": ("agents", "the shipped trained agents and their committed scores"),
    "show": ("results", "the metrics of finished run folders side by side (95%% intervals)"),
    "compare": ("results", "tables, figures and summary.md across run folders"),
    "report": ("results", "a comparison folder's page (index.html): tables, findings, clips"),
    "compact": ("results", "finished run folders reduced to what compare reads, for committing (removes step logs)"),
    "sweep": ("sweep", "methods x scenarios x seeds, resumable, local processes or Ray"),
    "bench": ("bench", "measure speeds, side by side in one run"),
    "captioner": ("captioner", "train the learned captioner (image -> template caption)"),
}
"""Every command, in the order ``lkbench --help`` lists them: the module of this package that adds its
options (its ``OPTIONS``) and runs it, and its one-line help."""


def build_parser(commands: Collection[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser of ``lkbench``: every command's options, or only those of ``commands``
    (the others listed by name and help alone, their modules not imported)."""
    parser = argparse.ArgumentParser(prog="lkbench", description="Lane-keeping benchmark on highway-env.")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, summary) in COMMANDS.items():
        command = subparsers.add_parser(name, help=summary)
        if commands is None or name in commands:
            importlib.import_module(f"{__name__}.{module}").OPTIONS[name](command)
    return parser


class _StderrHandler(logging.Handler):
    """Log lines as plain messages on the stderr of the moment (tests swap it)."""

    def emit(self, record: logging.LogRecord) -> None:
        print(self.format(record), file=sys.stderr)


def _show_library_log() -> None:
    """lkbench's progress and notes (INFO and up) on stderr; other packages' logs untouched."""
    logger = logging.getLogger("lkbench")
    if not any(isinstance(handler, _StderrHandler) for handler in logger.handlers):
        logger.addHandler(_StderrHandler())
        logger.setLevel(logging.INFO)
        logger.propagate = False


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``lkbench`` console script."""
    argv = sys.argv[1:] if argv is None else list(argv)
    # The command is the first word that is not an option: the top level takes no option with a value.
    named = [word for word in argv if not word.startswith("-")][:1]
    args = build_parser(named).parse_args(argv)
    _show_library_log()
    try:
        # A polite kill (SIGTERM) ends a command as Ctrl-C does: runs marked interrupted, workers stopped.
        with sigterm_interrupts():
            return args.func(args)
    except InputProblems as exc:
        for line in exc.problems:
            print(line, file=sys.stderr)
        return 2
    except InputError as exc:
        print(f"lkbench {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of stdout went away (`lkbench ... | head`): the work is done and saved, only
        # the printing is cut short. Point stdout at nothing so the interpreter's final flush is quiet.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception as exc:
        # lkbench's own failure, not the user's input: one line, and the traceback on request.
        if os.environ.get("LKBENCH_TRACEBACK"):
            raise
        print(
            f"lkbench {args.command}: internal error: {type(exc).__name__}: {exc} "
            "(LKBENCH_TRACEBACK=1 shows the traceback; please report it)",
            file=sys.stderr,
        )
        return 1
