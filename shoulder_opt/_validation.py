"""Input checking shared by the whole package (shapes, finiteness), with clear messages."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from shoulder_opt.errors import InputError

_FLOAT64 = np.dtype(np.float64)


def real_array(
    value: object, name: str, expected: object, unit: str, error: type[Exception] = InputError
) -> np.ndarray:
    """``value`` as a writable, C-contiguous float64 array (a copy where it is not one already:
    read-only, broadcast and strided inputs are copied, so numba kernels see one array type).

    Raises ``error`` naming ``name``, the ``expected`` shape and the ``unit`` for what is not a real
    number array: complex values (their imaginary part is never dropped silently), strings,
    booleans, objects and ragged sequences. Values (finiteness) are not checked here.
    """
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged nested sequences
        raise error(f"{name} must be a real numeric array of shape {expected} [{unit}], got {_short(value)}") from exc
    kind = arr.dtype.kind
    if kind == "O" and all(_is_real_number(v) for v in arr.flat):  # a container of mixed real scalars
        arr, kind = arr.astype(np.float64), "f"
    if kind not in "iuf":
        what = {"c": "complex", "b": "boolean", "U": "text", "S": "bytes"}.get(kind, f"{arr.dtype} ({_short(value)})")
        raise error(f"{name} must be a real numeric array of shape {expected} [{unit}], got {what} values")
    flags = arr.flags
    if arr.dtype is not _FLOAT64 or not (flags.c_contiguous and flags.writeable):
        arr = np.array(arr, dtype=np.float64, order="C")
    return arr


def _is_real_number(value: object) -> bool:
    """A real scalar (Python or numpy int/float, or anything with ``__float__`` that is not a
    bool, a string or complex)."""
    if isinstance(value, (bool, np.bool_, str, bytes, complex, np.complexfloating)):
        return False
    return isinstance(value, (int, float, np.integer, np.floating)) or hasattr(value, "__float__")


def _short(value: object) -> str:
    """``repr(value)`` cut to 80 characters (for messages)."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def as_vector_or_batch(
    value: object, width: int, name: str, unit: str, error: type[Exception] = InputError
) -> tuple[np.ndarray, bool]:
    """Return ``(array (N, width) float, was_single)`` for a ``(width,)`` or ``(N, width)`` input.

    Raises ``error`` (default :class:`InputError`) on a wrong shape or a non-finite entry.
    """
    arr = real_array(value, name, f"({width},) or (N, {width})", unit, error)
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
    arr = real_array(value, name, f"({width},)", unit, error)
    if arr.shape != (width,):
        raise error(f"{name} must have shape ({width},) [{unit}], got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise error(f"{name} must be finite [{unit}], got {arr.tolist()}")
    return arr


def as_finite_scalar(value: Any, name: str, unit: str, error: type[Exception] = InputError) -> float:
    """Return ``float(value)`` if it is a finite real scalar (not a bool, string or complex), else raise ``error``."""
    if isinstance(value, (bool, np.bool_, str, bytes, complex, np.complexfloating)):
        raise error(f"{name} must be a real number [{unit}], got {_short(value)}")
    try:
        out = float(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise error(f"{name} must be a real number [{unit}], got {_short(value)}") from exc
    if not np.isfinite(out):
        raise error(f"{name} must be finite [{unit}], got {out}")
    return out


def as_positive_scalar(
    value: Any, name: str, unit: str, zero_ok: bool = False, error: type[Exception] = InputError
) -> float:
    """:func:`as_finite_scalar`, and ``> 0`` (``>= 0`` with ``zero_ok``), else raise ``error``."""
    out = as_finite_scalar(value, name, unit, error)
    if out < 0.0 or (out == 0.0 and not zero_ok):
        raise error(f"{name} must be {'>= 0' if zero_ok else 'positive'} [{unit}], got {out}")
    return out


def as_integer(
    value: object, name: str, low: int, high: int | None = None, what: str = "", error: type[Exception] = InputError
) -> int:
    """``int(value)`` if it is an integer (not a bool) in ``[low, high]`` (``high`` None: no upper
    bound), else raise ``error``; ``what`` (e.g. ``"[samples]"``) follows the name in the message."""
    if (
        isinstance(value, (bool, np.bool_))
        or not isinstance(value, (int, np.integer))
        or value < low
        or (high is not None and value > high)
    ):
        if high is not None:
            kind = f"an integer in {low}..{high}"
        else:
            kind = {0: "a non-negative integer", 1: "a positive integer"}.get(low, f"an integer >= {low}")
        raise error(f"{name} must be {kind}{' ' + what if what else ''}, got {_short(value)}")
    return int(value)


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


def require_type(value: object, cls: type, name: str, error: type[Exception] = InputError) -> None:
    """Raise ``error`` naming ``name`` unless ``value`` is an instance of ``cls``."""
    if not isinstance(value, cls):
        article = "an" if cls.__name__[:1] in "AEIOU" else "a"
        raise error(f"{name} must be {article} {cls.__name__}, got {type(value).__name__}")


#: key under which :func:`state_of` lists the read-only arrays of an object's state
_READ_ONLY = "__read_only_arrays__"


def state_of(obj: object) -> dict[str, Any]:
    """``obj.__dict__`` for ``__getstate__``, with the names of its read-only arrays: a pickled or
    deep-copied numpy array comes back writable, which numba compiles as another type (the first
    call of a copy would load or compile kernels) and which would let a copy's read-only arrays be
    edited. :func:`restore_state` makes them read-only again."""
    state = obj.__dict__.copy()
    state[_READ_ONLY] = tuple(k for k, v in state.items() if isinstance(v, np.ndarray) and not v.flags.writeable)
    return state


def restore_state(obj: object, state: dict[str, Any]) -> None:
    """``__setstate__`` of a state from :func:`state_of`."""
    state = dict(state)
    names = state.pop(_READ_ONLY, ())
    obj.__dict__.update(state)
    for name in names:
        getattr(obj, name).flags.writeable = False
