"""Optional numba acceleration: one switch and one loader for every compiled kernel module.

numba is optional (``pip install "shoulder_opt[fast]"``, part of ``all``). Kernel modules
(``shoulder_opt.allocation._jit``, ``shoulder_opt.kinematics._jit``) import numba at their top
and compile with explicit signatures and ``cache=True``: the first import ever compiles
(seconds), later ones load the on-disk cache. :func:`load` returns such a module, or None when
numba is not installed or ``SHOULDER_OPT_NO_JIT`` is set to anything but ``""`` / ``"0"``; the
callers then run their pure-Python paths, which give the same answers (the tests compare them).
"""

from __future__ import annotations

import importlib
import os

_loaded: dict[str, object] = {}
#: why a kernel module is unavailable, by module name
unavailable_reason: dict[str, str] = {}


def disabled() -> bool:
    """True if ``SHOULDER_OPT_NO_JIT`` turns the compiled kernels off."""
    return os.environ.get("SHOULDER_OPT_NO_JIT", "") not in ("", "0")


def load(module: str):
    """The kernel module ``module`` (imported and compiled once), or None (see the module doc)."""
    if module in _loaded:
        return _loaded[module]
    kernels = None
    if disabled():
        unavailable_reason[module] = "disabled by SHOULDER_OPT_NO_JIT"
    else:
        try:
            kernels = importlib.import_module(module)
        except ImportError as exc:
            unavailable_reason[module] = f"numba is not installed ({exc}); pip install 'shoulder_opt[fast]'"
    _loaded[module] = kernels
    return kernels
