"""Errors of :mod:`shoulder_opt.studies` (all derive from :class:`~shoulder_opt.errors.ShoulderOptError`)."""

from __future__ import annotations

import importlib
from types import ModuleType

from shoulder_opt.errors import InputError, ShoulderOptError


class StudyError(InputError):
    """A design study or campaign request is malformed (bad settings, bounds, objectives)."""


class SpecError(StudyError):
    """A campaign spec (TOML) is invalid: unknown parameter, empty grid, bad range or value."""


class CampaignError(ShoulderOptError):
    """A campaign could not run (unreadable dataset, a task failed on every retry, no cluster)."""


class StudiesUnavailable(ShoulderOptError, ImportError):
    """An optional package of the ``studies`` extra is missing: ``pip install "shoulder_opt[studies]"``."""


def require(module: str) -> ModuleType:
    """Import the optional package ``module`` (dask, distributed, pandas, pyarrow, pymoo, tqdm) or raise
    :class:`StudiesUnavailable` naming the extra."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise StudiesUnavailable(
            f'{module} is needed for design studies and campaigns: pip install "shoulder_opt[studies]" (or [all])'
        ) from exc
