"""Input checking shared by the whole package (shapes, finiteness), with clear messages."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from shoulder_opt.errors import InputError


def as_vector_or_batch(
    value: object, width: int, name: str, unit: str, error: type[Exception] = InputError
) -> tuple[np.ndarray, bool]:
    """Return ``(array (N, width) float, was_single)`` for a ``(width,)`` or ``(N, width)`` input.

    Raises ``error`` (default :class:`InputError`) on a wrong shape or a non-finite entry.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise error(f"{name} must be numeric of shape ({width},) or (N, {width}) [{unit}], got {value!r}") from exc
    if arr.ndim == 1 and arr.shape[0] == width:
        single = True
        arr = arr[None, :]
    elif arr.ndim == 2 and arr.shape[1] == width:
        single = False
    else:
        raise error(f"{name} must have shape ({width},) or (N, {width}) [{unit}], got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise error(f"{name} must be finite [{unit}], got {arr[tuple(bad)]} at index {tuple(int(i) for i in bad)}")
    return arr, single


def as_vector(value: object, width: int, name: str, unit: str, error: type[Exception] = InputError) -> np.ndarray:
    """Return a finite float vector of shape ``(width,)`` or raise ``error`` naming ``name``."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise error(f"{name} must be numeric of shape ({width},) [{unit}], got {value!r}") from exc
    if arr.shape != (width,):
        raise error(f"{name} must have shape ({width},) [{unit}], got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise error(f"{name} must be finite [{unit}], got {arr.tolist()}")
    return arr


def as_finite_scalar(value: Any, name: str, unit: str, error: type[Exception] = InputError) -> float:
    """Return ``float(value)`` if it is a finite real scalar, else raise ``error``."""
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise error(f"{name} must be a real number [{unit}], got {value!r}") from exc
    if not np.isfinite(out):
        raise error(f"{name} must be finite [{unit}], got {out}")
    return out


def read_only(value: object) -> np.ndarray:
    """A read-only float64 copy of ``value``."""
    out = np.array(value, dtype=np.float64)
    out.flags.writeable = False
    return out


def coerce_real_fields(obj: object, names: tuple[str, ...], error: type[Exception]) -> None:
    """In ``__post_init__`` of a frozen dataclass: store each field ``names`` as ``float``; raise
    ``error`` naming ``Class.field`` when one is not a finite real number (bools and strings too)."""
    owner = type(obj).__name__
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise error(f"{owner}.{name} must be a real number, got {value!r}")
        if not math.isfinite(value):
            raise error(f"{owner}.{name} must be finite, got {value}")
        object.__setattr__(obj, name, float(value))
