"""The argparse ``type=`` helpers of every verb's numeric flags, and the ``--overwrite`` flag.

A value out of its range stops the command before any work, as one line naming the flag
(argparse adds the flag's name to the message raised here).
"""

from __future__ import annotations

import argparse
import math


def _number(text, kind):
    try:
        value = kind(text)
    except ValueError:
        noun = "a whole number" if kind is int else "a number"
        raise argparse.ArgumentTypeError(f"must be {noun}, got {text!r}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def int_at_least(low: int):
    """A whole number of at least ``low`` (e.g. a crop side of a few pixels)."""

    def parse(text) -> int:
        value = _number(text, int)
        if value < low:
            raise argparse.ArgumentTypeError(f"must be {low} or more, got {text}")
        return value

    parse.__name__ = f"int_at_least_{low}"
    return parse


positive_int = int_at_least(1)
non_negative_int = int_at_least(0)


def positive_float(text) -> float:
    value = _number(text, float)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be more than 0, got {text}")
    return value


def non_negative_float(text) -> float:
    value = _number(text, float)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {text}")
    return value


def fraction(text) -> float:
    """A share of something that may be none of it but not all: 0 <= x < 1."""
    value = _number(text, float)
    if not 0 <= value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 0 and less than 1, got {text}")
    return value


def share(text) -> float:
    """A share of something that is some and at most all of it: 0 < x <= 1."""
    value = _number(text, float)
    if not 0 < value <= 1:
        raise argparse.ArgumentTypeError(f"must be more than 0 and at most 1, got {text}")
    return value


def add_overwrite(parser, what: str) -> None:
    """``--overwrite``: the only way to replace an existing output (pipeline.core.outputs)."""
    parser.add_argument("--overwrite", action="store_true", help=f"replace {what}")
