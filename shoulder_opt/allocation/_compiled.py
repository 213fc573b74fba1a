"""Compiled (numba) kernels of the exact four-leg allocation path, per sample and batched.

The same maths as :func:`shoulder_opt.allocation.nullspace.solve_exact`, written for numba on
arrays: null vector and minimum-norm particular solution from the 3x3 minors, the interval of
admissible internal force, the force-step and preload relaxations, and the closed-form 1-D
objective. Operations are in the same order as the pure-Python path, so the two agree to
rounding (the tests compare them). What the kernels do not cover is handed back as a negative
code and the caller runs the pure-Python path: an infeasible torque (which needs the bounded
least squares of scipy), a rank-deficient Jacobian, non-finite input (so that the error message
is the pure-Python one), and failed actuators (the allocator does not use the kernels then).

numba is optional (see :mod:`shoulder_opt._numba`): :func:`load` returns None when it is not
installed or when ``SHOULDER_OPT_NO_JIT=1``; the allocator then uses the pure-Python path. The
allocator loads the kernels when it is constructed (compiled with explicit signatures, any
memory layout, and cached on disk), so a controller never hits a compilation in its loop.

Output buffer of one sample (``OUT_LEN`` float64): forces ``[0:4]`` [N], torque error
``[4:7]`` [N m], unit null vector ``[7:11]``, minors ``[11:15]``, internal force ``[15]`` [N],
margin ``[16]`` [N], smallest force ``[17]`` [N], status code ``[18]``.

Parameter vector (``PARAM_LEN`` float64, :func:`params`): lower ``[0:4]``, upper ``[4:8]``,
weights ``[8:12]``, bound tolerance ``[12]``, preload ``[13]`` (NaN: none), continuity ``[14]``,
max step ``[15]`` (NaN: none), objective code ``[16]``.
"""

from __future__ import annotations

import math

import numpy as np

from shoulder_opt import _numba
from shoulder_opt.allocation.result import _LEN as OUT_LEN  # noqa: F401 - the kernels' buffer length
from shoulder_opt.allocation.result import AllocationStatus, Objective

PARAM_LEN = 17
#: kernel status codes (>= 0: a result; < 0: hand back to the pure-Python path)
STATUS_OF_CODE = (AllocationStatus.OPTIMAL, AllocationStatus.PRELOAD_INFEASIBLE, AllocationStatus.RATE_LIMITED)
CODE_FALLBACK = -1  # infeasible torque or rank-deficient J
CODE_BAD_INPUT = -2  # non-finite or wrongly shaped input
_MODULE = "shoulder_opt.allocation._jit"
OBJECTIVE_CODE = {Objective.MIN_NORM: 0, Objective.PRELOAD: 1, Objective.MAX_MARGIN: 2, Objective.MIN_MAX: 3}


def params(spec) -> np.ndarray:
    """Parameter vector of the kernels for an :class:`~.spec.AllocationSpec` (four working legs)."""
    P = np.empty(PARAM_LEN)
    P[0:4] = spec._lo
    P[4:8] = spec._hi
    P[8:12] = spec._w
    P[12] = spec._tol
    P[13] = math.nan if spec.preload is None else spec.preload
    P[14] = spec.continuity
    P[15] = math.nan if spec.max_step is None else spec.max_step
    P[16] = OBJECTIVE_CODE[spec.objective]
    return P


def available() -> bool:
    """True if the compiled kernels can be used (numba installed and not disabled)."""
    return load() is not None


def load():
    """The compiled kernels module (``single``, ``single_angles``, ``batch``, ``batch_angles``),
    or None if numba is not installed or ``SHOULDER_OPT_NO_JIT`` is set (reason in
    :func:`unavailable_reason`). The first call compiles or loads the on-disk cache."""
    return _numba.load(_MODULE)


def unavailable_reason() -> str | None:
    """Why the kernels are unavailable (None if they are available or not tried yet)."""
    return _numba.unavailable_reason.get(_MODULE)
