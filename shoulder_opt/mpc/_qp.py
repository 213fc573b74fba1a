"""Access to the QP layer :mod:`shoulder_opt.qp` (persistent, warm-started solver handles).

Temporary fallback until the QP layer is on main: a minimal raw-OSQP handle with the layer's
``update``/``solve`` interface (OSQP only).
"""

from __future__ import annotations

try:  # the real layer
    from shoulder_opt.qp import QuadraticProgram, make_solver  # noqa: F401

    HAVE_QP_LAYER = True
except ImportError:  # pragma: no cover - removed once the layer is on main
    HAVE_QP_LAYER = False
    import time
    from types import SimpleNamespace

    import numpy as np
    import osqp
    import scipy.sparse as sp

    from shoulder_opt.errors import SolverNotFound

    def QuadraticProgram(P, q, A=None, b=None, C=None, l=None, u=None, lb=None, ub=None):  # noqa: N802
        return SimpleNamespace(P=P, q=q, A=A, b=b, C=C, l=l, u=u, lb=lb, ub=ub)

    class _Handle:
        def __init__(self, prob, settings):
            self.problem = prob
            self.nA = prob.A.shape[0]
            M = sp.vstack((prob.A, prob.C), format="csc")
            self._lo = np.concatenate((prob.b, prob.l))
            self._up = np.concatenate((prob.b, prob.u))
            s = {"verbose": False}
            s.update(settings)
            self._o = osqp.OSQP()
            self._o.setup(sp.triu(prob.P, format="csc"), prob.q, M, self._lo, self._up, **s)

        def update(self, q=None, b=None, l=None, u=None, A=None, C=None, **_):
            if b is not None:
                self._lo[: self.nA] = b
                self._up[: self.nA] = b
            if l is not None:
                self._lo[self.nA :] = l
            if u is not None:
                self._up[self.nA :] = u
            kw = {"l": self._lo, "u": self._up}
            if q is not None:
                kw["q"] = q
            if A is not None or C is not None:
                kw["Ax"] = sp.vstack((A, C), format="csc").data
            self._o.update(**kw)

        def warm_start(self, x=None, **_):
            self._o.warm_start(x=x)

        def solve(self):
            t0 = time.perf_counter()
            r = self._o.solve(raise_error=False)
            text = str(r.info.status).lower()
            st = ("solved_inaccurate" if "inaccurate" in text and "solved" in text else "solved" if text == "solved"
                  else "max_iter" if "iter" in text else "primal_infeasible" if "primal infeas" in text
                  else "dual_infeasible" if "dual infeas" in text else "error")
            return SimpleNamespace(x=r.x, status=st, found=st in ("solved", "solved_inaccurate"),
                                   iterations=r.info.iter, solve_time=time.perf_counter() - t0)

    def make_solver(problem, solver="osqp", **settings):
        if solver != "osqp":
            raise SolverNotFound(f"solver {solver!r} needs the QP layer shoulder_opt.qp")
        return _Handle(problem, settings)
