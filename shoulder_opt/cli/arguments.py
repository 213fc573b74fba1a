"""Shared by several commands: argparse ``type=`` converters (seeds, counts, output
paths; a bad value is an argparse error, one line, exit code 2, never a traceback later on) and
:func:`format_vector` for printed results."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

#: the largest ``--samples`` any command accepts (its arrays are allocated at once)
MAX_SAMPLES = 10_000_000


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def seed(text: str) -> int:
    """A random seed: an integer >= 0."""
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"a seed must be an integer >= 0, got {value}")
    return value


def sample_count(text: str) -> int:
    """A number of samples: an integer in 1..MAX_SAMPLES."""
    value = _integer(text)
    if not 1 <= value <= MAX_SAMPLES:
        raise argparse.ArgumentTypeError(f"expected an integer in 1..{MAX_SAMPLES}, got {value}")
    return value


def output_directory(text: str) -> str:
    """A directory to write into: absent (created later) or a directory, not an existing file."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} exists and is not a directory")
    for parent in path.parents:
        if parent.exists() and not parent.is_dir():
            raise argparse.ArgumentTypeError(f"{str(parent)!r} (in {text!r}) is a file, not a directory")
    return text


def add_output_directory(parser: Any, help_text: str, default: str | None = None) -> None:
    """Add ``--out DIR`` (checked by :func:`output_directory`) to the argparse ``parser``."""
    parser.add_argument("--out", type=output_directory, default=default, metavar="DIR", help=help_text)


def output_file(text: str) -> str:
    """A file to write: not an existing directory, its parents absent or directories."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a directory, expected a file path")
    output_directory(str(path.parent))
    return text


def format_vector(values: object, digits: int = 6) -> str:
    """``"(x, y, ...)"`` with ``digits`` decimals (no ``-0.000``; values too large to round printed as they are)."""
    v = np.atleast_1d(np.asarray(values, dtype=float))
    with np.errstate(all="ignore"):  # huge values overflow the rounding: printed as they are
        rounded = np.round(v, digits) + 0.0  # + 0.0: no "-0.000"
    rounded = np.where(np.isfinite(rounded), rounded, v)
    return "(" + ", ".join(f"{x:.{digits}f}" for x in rounded) + ")"
