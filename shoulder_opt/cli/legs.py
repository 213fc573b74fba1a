"""Leg numbers on the command line: 1..4 as in the paper (the library counts legs 0..3).

Every sub-command takes and prints leg numbers 1..4 and converts with :func:`library_leg` when it
calls the library; nothing else in the package counts from 1.
"""

from __future__ import annotations

import argparse

#: added to the help text of every option that takes a leg
LEG_HELP = "legs numbered 1..4 as in the paper"
N_LEGS = 4


def leg_number(text: str) -> int:
    """``argparse`` type of a leg option: the integer 1..4 in ``text``, else a usage error."""
    try:
        number = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a leg is an integer 1..{N_LEGS} ({LEG_HELP}), got {text!r}") from None
    if not 1 <= number <= N_LEGS:
        raise argparse.ArgumentTypeError(f"leg {number} does not exist: {LEG_HELP}, expected 1..{N_LEGS}")
    return number


def library_leg(number: int) -> int:
    """The library's index 0..3 of the command-line leg ``number`` 1..4."""
    return number - 1
