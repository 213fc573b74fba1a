"""Shared by several commands: argparse ``type=`` converters (seeds, counts, output
paths; a bad value is an argparse error, one line, exit code 2, never a traceback later on),
:func:`refuse_given` for options a mode would ignore, and :func:`format_vector` for printed results."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable, Iterable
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


def finite_float(text: str) -> float:
    """A finite real number (NaN and inf refused here, where the option's unit is the CLI's, e.g. deg)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def float_in(low: float, high: float = math.inf, unit: str = "") -> Callable[[str], float]:
    """An argparse type: a finite real number in ``[low, high]``, in the option's own (CLI) unit."""
    where = f">= {low:g}" if high == math.inf else f"in [{low:g}, {high:g}]"
    where += f" {unit}" if unit else ""

    def parse(text: str) -> float:
        value = finite_float(text)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"expected a number {where}, got {text!r}")
        return value

    return parse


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


def png_file(text: str) -> str:
    """A PNG file to write (:func:`output_file`): ``.png`` appended to a name without a suffix (as
    matplotlib does), any other suffix refused."""
    path = Path(output_file(text))  # a directory given is refused, not taken for a name to append to
    if not path.suffix:
        text = str(path.with_name(path.name + ".png"))
    elif path.suffix.lower() != ".png":
        raise argparse.ArgumentTypeError(
            f"expected a .png path (or one without a suffix: .png is appended), got {text!r}"
        )
    return output_file(text)


def write_json(data: object, path: str, error: type[Exception]) -> None:
    """Write ``data`` as indented JSON to ``path`` (``--json``); ``error`` when it cannot be written."""
    try:
        Path(path).write_text(json.dumps(data, indent=2) + "\n")
    except OSError as exc:
        raise error(f"--json: cannot write {path}: {exc.strerror}") from exc


def remember_defaults(parser: argparse.ArgumentParser, dests: Iterable[str]) -> None:
    """Record the defaults of the options ``dests`` of ``parser`` on its parsed arguments (for
    :func:`given`); call after their ``add_argument``."""
    parser.set_defaults(option_defaults={dest: parser.get_default(dest) for dest in dests})


def given(args: argparse.Namespace, dest: str) -> bool:
    """Whether the option ``dest`` was set to other than its default (:func:`remember_defaults`)."""
    defaults: dict[str, Any] = getattr(args, "option_defaults", {})
    return dest in defaults and getattr(args, dest) != defaults[dest]


def refuse_given(args: argparse.Namespace, flags: dict[str, str], why: str, error: type[Exception]) -> None:
    """``error`` naming the options of ``flags`` (dest -> flag) that are given, with ``why`` they
    would be ignored (e.g. ``"belong to the noise study (--noise SIGMA)"``); nothing if none is."""
    wrong = [flag for dest, flag in flags.items() if given(args, dest)]
    if wrong:
        raise error(f"{', '.join(wrong)}: {why}; drop {'them' if len(wrong) > 1 else 'it'}")


def check_cluster_options(args: argparse.Namespace, error: type[Exception]) -> None:
    """``--serial``, ``--scheduler ADDR`` and ``--workers N`` of the study commands: ``error`` for
    a combination where one would be ignored."""
    if args.serial and args.scheduler:
        raise error("--serial and --scheduler exclude each other")
    if args.workers is not None and (args.serial or args.scheduler):
        raise error(
            "--workers sizes the local cluster: not with --serial or --scheduler "
            "(a running scheduler has its own workers)"
        )


#: the least-squares residual [m] above which ``estimate`` (and ``fk --lsq``) warn that the lengths
#: fit no pose, unless ``--sigma`` is given: then RESIDUAL_SIGMAS times it
RESIDUAL_WARNING = 1e-3
RESIDUAL_SIGMAS = 5.0


def print_pose_warnings(
    robot: Any, angles: object, lengths: object = None, residual: float | None = None, sigma: float | None = None
) -> None:
    """Print the warnings of a pose ``angles`` [rad] of ``robot`` (a HydraulicShoulder): outside the
    workspace box; with ``lengths`` [m], a leg outside the stroke; with a least-squares ``residual``
    [m], one above RESIDUAL_WARNING (or RESIDUAL_SIGMAS * ``sigma``, the length noise std)."""
    g = robot.geometry
    if not robot.in_workspace(angles):
        excess = np.degrees(np.max(np.abs(np.asarray(angles, dtype=float))) - g.workspace_limit)
        print(
            f"warning: outside the workspace |theta| <= {np.degrees(g.workspace_limit):.1f} deg (by {excess:.3g} deg)"
        )
    if lengths is not None and not robot.within_stroke(lengths):
        print(f"warning: a leg is outside the stroke [{g.stroke_min}, {g.stroke_max}] m")
    if residual is not None:
        bound, why = RESIDUAL_WARNING, "1 mm"
        if sigma is not None and sigma > 0:
            bound, why = RESIDUAL_SIGMAS * sigma, f"{RESIDUAL_SIGMAS:g} * --sigma"
        if not residual <= bound:
            print(
                f"warning: residual {residual:.3e} m above {bound:.3g} m ({why}): these lengths fit no pose "
                "(inconsistent lengths or a faulty sensor); the angles are only the best fit"
            )


def format_vector(values: object, digits: int = 6) -> str:
    """``"(x, y, ...)"`` with ``digits`` decimals (no ``-0.000``; values too large to round printed as they are)."""
    v = np.atleast_1d(np.asarray(values, dtype=float))
    with np.errstate(all="ignore"):  # huge values overflow the rounding: printed as they are
        rounded = np.round(v, digits) + 0.0  # + 0.0: no "-0.000"
    rounded = np.where(np.isfinite(rounded), rounded, v)
    return "(" + ", ".join(f"{x:.{digits}f}" for x in rounded) + ")"
