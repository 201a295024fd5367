"""What the command modules share: the post-parse input error, the metric listing, the core count check."""

from __future__ import annotations

import os
import sys

from lkbench.errors import InputError

__all__ = ["UsageError", "check_cores", "command_line", "print_metrics", "split"]


class UsageError(InputError):
    """Bad input found after parsing: printed as one line, exit 2."""


def command_line() -> tuple[str, ...]:
    """The command as typed, for a run's provenance (``lkbench run --method pid ...``)."""
    return ("lkbench", *sys.argv[1:])


def print_metrics(title: str, metrics: dict) -> None:
    print(title)
    width = max(map(len, metrics), default=0)  # the longest name sets the column: the values stay in line
    for key, value in metrics.items():
        shown = f"{value:.4f}" if isinstance(value, float) else str(value)
        print(f"  {key:<{width}} {shown}")


def check_cores(flag: str, count: int) -> None:
    """Refuse a process or thread count outside 1..this machine's cores."""
    cores = os.cpu_count() or 1
    if not 1 <= count <= cores:
        raise UsageError(f"{flag}: {count} (allowed: 1..{cores}, this machine's cores)")


def split(text: str | None, cast=str, option: str = "") -> list | None:
    """A comma-separated option as a list (None where not given), each item ``cast``."""
    if text is None:
        return None
    try:
        return [cast(item.strip()) for item in text.split(",") if item.strip()]
    except ValueError:
        raise UsageError(f"{option}: {text!r} is not a comma-separated list of integers (e.g. 0,1,2)") from None
