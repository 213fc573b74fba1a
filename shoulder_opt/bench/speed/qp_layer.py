"""QP-layer speed: the persistent handle of :func:`shoulder_opt.qp.make_solver` against the raw
solver APIs (OSQP, ProxQP sparse and dense) and one-shot ``qpsolvers.solve_qp``.

Problem: a linear MPC of a 3-input, 3-state discrete-time system (a stand-in for the shoulder's
joint-space model), horizon N = 20, states and inputs both decision variables:

* variables  z = (x_1..x_N, u_0..u_{N-1}):  n = 120
* equalities x_{k+1} = A x_k + B u_k (x_0 given):  60 rows, b changes with x_0 every sample
* two-sided rows: 2 outputs per step (40 rows) and input rates u_k - u_{k-1} (60 rows)
* box bounds on every variable (120), tightened / relaxed per sample
* cost: tracking of a moving reference (q changes every sample)

Each sample changes q, b, l, u, lb and ub. Raw loops get their stacked vectors precomputed
outside the timed region (the strictest comparison for the handle); every loop is warm started
and uses the same tolerances. Each solver family runs as one block over the sample sequence
(an MPC process keeps one solver hot); inside a block raw and handle alternate on the same
sample, and which goes first alternates too. (Interleaving all solvers sample by sample lets
their workspaces evict each other from cache, which inflates the handle's fixed Python overhead.)
Writes ``<out_dir>/qp_layer.{md,json}`` (``qp_layer_quick`` with ``quick``: 300 samples, not 2000).
"""

from __future__ import annotations

import platform
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import osqp
import qpsolvers
import scipy.sparse as sp
from proxsuite import proxqp

from shoulder_opt.bench.speed.timing import (
    SpeedReport,
    native_output_silenced,
    write_benchmark_report,
)
from shoulder_opt.errors import ShoulderOptError
from shoulder_opt.qp import QuadraticProgram, make_solver
from shoulder_opt.qp.registry import resolve, translate_settings

NAME = "qp_layer"
EPS = 1e-5


#: One MPC sample's data: q, b, l, u, lb, ub.
SampleData = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def build_mpc(N: int = 20) -> tuple[QuadraticProgram, Callable[[int], SampleData]]:
    """The MPC QP at sample 0 and ``sample(k) -> (q, b, l, u, lb, ub)`` for every sample."""
    nx = nu = 3
    dt = 0.01
    Ad = np.eye(nx) + dt * np.array([[0.0, 1.0, 0.0], [-1.0, -0.5, 0.3], [0.2, 0.0, -0.8]])
    Bd = dt * np.array([[1.0, 0.0, 0.2], [0.0, 1.0, 0.0], [0.1, 0.3, 1.0]])
    Cy = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, -0.3]])
    nX, nU = nx * N, nu * N
    # dynamics: x_{k+1} - A x_k - B u_k = 0   (x_0 term moved to b)
    Sx = sp.eye(nX) - sp.kron(sp.eye(N, k=-1), Ad)
    Su = -sp.kron(sp.eye(N), Bd)
    Aeq = sp.hstack([Sx, Su]).tocsc()
    # outputs y_k = Cy x_k, rates u_k - u_{k-1}
    Cout = sp.hstack([sp.kron(sp.eye(N), Cy), sp.csc_matrix((2 * N, nU))])
    D = sp.eye(N) - sp.eye(N, k=-1)
    Crate = sp.hstack([sp.csc_matrix((nU, nX)), sp.kron(D, sp.eye(nu))])
    C = sp.vstack([Cout, Crate]).tocsc()
    Qx = sp.kron(sp.eye(N), sp.diags([10.0, 1.0, 5.0]))
    Ru = sp.kron(sp.eye(N), sp.diags([0.1, 0.1, 0.1]))
    P = sp.block_diag([Qx, Ru + 0.5 * (D.T @ D).__class__(sp.kron(D.T @ D, sp.eye(nu)))]).tocsc()
    P = ((P + P.T) * 0.5).tocsc()
    ymax = 1.5
    du = 0.2 * np.ones(nU)

    def sample(k: int) -> SampleData:
        """Data of sample k: q, b, l, u, lb, ub."""
        phase = 0.05 * k
        x0k = np.array([np.sin(phase), np.cos(phase), 0.3 * np.sin(2 * phase)])
        ref = np.tile([np.sin(phase + 0.3), 0.5 * np.cos(phase)], N)
        xref = np.zeros(nX)
        xref[0::3], xref[1::3] = ref[0::2], ref[1::2]
        q = np.concatenate([-(Qx @ xref), np.zeros(nU)])
        b = np.zeros(nX)
        b[:nx] = Ad @ x0k
        l = np.concatenate([-ymax * np.ones(2 * N), -du])
        u = np.concatenate([ymax * np.ones(2 * N), du])
        l[2 * N : 2 * N + nu] += 0.0  # u_{-1} = 0
        umax = 2.0 + 0.5 * np.sin(0.1 * k)
        lb = np.concatenate([-5.0 * np.ones(nX), -umax * np.ones(nU)])
        ub = np.concatenate([5.0 * np.ones(nX), umax * np.ones(nU)])
        return q, b, l, u, lb, ub

    q, b, l, u, lb, ub = sample(0)
    prob = QuadraticProgram(P, q, A=Aeq, b=b, C=C, l=l, u=u, lb=lb, ub=ub)
    return prob, sample


def pct(times: Sequence[float] | np.ndarray) -> dict[str, float]:
    """Median, p90 and mean of ``times`` [s], in microseconds."""
    a = np.asarray(times)
    return {
        "median_us": float(np.median(a) * 1e6),
        "p90_us": float(np.percentile(a, 90) * 1e6),
        "mean_us": float(np.mean(a) * 1e6),
    }


def proxqp_settings(qp: proxqp.sparse.QP | proxqp.dense.QP, settings: dict[str, Any]) -> None:
    """Quiet ProxQP with ``settings`` (the translated ones of the handle; ``time_limit`` is the
    handle's own, ProxSuite has none)."""
    qp.settings.verbose = False
    for key, value in settings.items():
        if key != "time_limit":
            setattr(qp.settings, key, value)


def measure(samples: int) -> dict:
    """Time every variant over ``samples`` MPC samples; the JSON content."""
    prob, sample = build_mpc()
    n, n_eq, n_in = prob.n, prob.n_eq, prob.n_in
    P, A, C = prob.P, prob.A, prob.C
    if not (isinstance(P, sp.csc_matrix) and isinstance(A, sp.csc_matrix) and isinstance(C, sp.csc_matrix)):
        raise ShoulderOptError("the benchmark MPC QP must hold sparse (CSC) P, A and C")
    # the raw solvers get writable copies (the problem's matrices are read-only; ProxQP refuses those)
    P, A, C = P.copy(), A.copy(), C.copy()
    data = [sample(k) for k in range(samples)]
    stacked = [(q, np.concatenate([b, l, lb]), np.concatenate([b, u, ub])) for q, b, l, u, lb, ub in data]
    settings = {"eps_abs": EPS, "eps_rel": EPS}
    # the raw loops get the settings the handle's backend gets (the translated contract)
    native = {name: translate_settings(name, resolve(name)[1], settings)[0] for name in ("osqp", "proxqp")}

    # --- raw OSQP --------------------------------------------------------------------------
    Ast = sp.vstack([A, C, sp.eye(n)]).tocsc()
    raw_osqp = osqp.OSQP()
    raw_osqp.setup(
        sp.triu(P, format="csc"),
        np.array(prob.q),
        Ast,
        stacked[0][1],
        stacked[0][2],
        verbose=False,
        **native["osqp"],
    )
    h_osqp = make_solver(prob, "osqp", **settings)
    # --- raw ProxQP sparse (box as rows) and dense (native box) ------------------------------
    Cst = sp.vstack([C, sp.eye(n)]).tocsc()
    lo_sp = [np.concatenate([l, lb]) for _, _, l, _, lb, _ in data]
    up_sp = [np.concatenate([u, ub]) for _, _, _, u, _, ub in data]
    raw_pxs = proxqp.sparse.QP(n, n_eq, n_in + n)
    proxqp_settings(raw_pxs, native["proxqp"])
    raw_pxs.init(P, np.array(prob.q), A, np.array(prob.b), Cst, lo_sp[0], up_sp[0])
    raw_pxs.solve()
    raw_pxs.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
    h_pxs = make_solver(prob, "proxqp_sparse", **settings)
    h_pxs.solve()
    raw_pxd = proxqp.dense.QP(n, n_eq, n_in, True)
    proxqp_settings(raw_pxd, native["proxqp"])
    raw_pxd.init(
        P.toarray(),
        np.array(prob.q),
        A.toarray(),
        np.array(prob.b),
        C.toarray(),
        np.array(prob.l),
        np.array(prob.u),
        np.array(prob.lb),
        np.array(prob.ub),
    )
    raw_pxd.solve()
    raw_pxd.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
    h_pxd = make_solver(prob, "proxqp", **settings)
    h_pxd.solve()
    # qpsolvers per call (G/h form precomputed)
    G = sp.vstack([C, -C]).tocsc()
    hs = [np.concatenate([u, -l]) for _, _, l, u, _, _ in data]

    t: dict[str, list[float]] = {
        k: []
        for k in (
            "osqp_raw",
            "osqp_handle",
            "pxs_raw",
            "pxs_handle",
            "pxd_raw",
            "pxd_handle",
            "qpsolvers_osqp",
            "qpsolvers_proxqp",
        )
    }
    iters: dict[str, list[int]] = {k: [] for k in ("osqp_raw", "osqp_handle")}
    maxdiff = {"osqp": 0.0, "proxqp_sparse": 0.0, "proxqp": 0.0}
    pc = time.perf_counter
    n_qps = min(samples, 300)

    def pair(k, raw_fn, handle_fn, key):
        """Time raw and handle on sample k; alternate which goes first (cache-order bias)."""
        order = (raw_fn, handle_fn) if k % 2 == 0 else (handle_fn, raw_fn)
        out = {}
        for fn in order:
            t0 = pc()
            res = fn()
            out[fn] = (pc() - t0, res)
        t[f"{key}_raw"].append(out[raw_fn][0])
        t[f"{key}_handle"].append(out[handle_fn][0])
        return out[raw_fn][1], out[handle_fn][1]

    def closures(k):
        q, b, l, u, lb, ub = data[k]
        _, lo, up = stacked[k]

        def osqp_raw():
            raw_osqp.update(q=q, l=lo, u=up)
            return raw_osqp.solve(raise_error=False)

        def osqp_handle():
            h_osqp.update(q=q, b=b, l=l, u=u, lb=lb, ub=ub)
            return h_osqp.solve()

        def pxs_raw():
            raw_pxs.update(g=q, b=b, l=lo_sp[k], u=up_sp[k])
            raw_pxs.solve()

        def pxs_handle():
            h_pxs.update(q=q, b=b, l=l, u=u, lb=lb, ub=ub)
            return h_pxs.solve()

        def pxd_raw():
            raw_pxd.update(g=q, b=b, l=l, u=u, l_box=lb, u_box=ub)
            raw_pxd.solve()

        def pxd_handle():
            h_pxd.update(q=q, b=b, l=l, u=u, lb=lb, ub=ub)
            return h_pxd.solve()

        return {"osqp": (osqp_raw, osqp_handle), "pxs": (pxs_raw, pxs_handle), "pxd": (pxd_raw, pxd_handle)}

    # one block per solver (as in an MPC process, which keeps one solver hot); inside a block
    # raw and handle alternate on the same sample sequence
    for key in ("osqp", "pxs", "pxd"):
        for k in range(samples):
            raw_fn, handle_fn = closures(k)[key]
            r, s = pair(k, raw_fn, handle_fn, key)
            if key == "osqp":
                iters["osqp_raw"].append(r.info.iter)
                iters["osqp_handle"].append(s.iterations)
                maxdiff["osqp"] = max(maxdiff["osqp"], float(np.abs(r.x - s.x).max()))
            elif key == "pxs":
                maxdiff["proxqp_sparse"] = max(maxdiff["proxqp_sparse"], float(np.abs(raw_pxs.results.x - s.x).max()))
            else:
                maxdiff["proxqp"] = max(maxdiff["proxqp"], float(np.abs(raw_pxd.results.x - s.x).max()))

    with warnings.catch_warnings(), native_output_silenced():
        warnings.simplefilter("ignore")
        for k in range(n_qps):
            q, b, _l, _u, lb, ub = data[k]
            t0 = pc()
            qpsolvers.solve_qp(P, q, G, hs[k], A, b, lb, ub, solver="osqp", eps_abs=EPS, eps_rel=EPS)
            t1 = pc()
            qpsolvers.solve_qp(P, q, G, hs[k], A, b, lb, ub, solver="proxqp", eps_abs=EPS, eps_rel=EPS)
            t2 = pc()
            t["qpsolvers_osqp"].append(t1 - t0)
            t["qpsolvers_proxqp"].append(t2 - t1)

    stats = {k: pct(v) for k, v in t.items()}

    def paired(key):
        """Median over samples of handle_k / raw_k (adjacent in time: cancels load drift)."""
        return float(np.median(np.asarray(t[f"{key}_handle"]) / np.asarray(t[f"{key}_raw"])))

    med = {k: v["median_us"] for k, v in stats.items()}
    p90 = {k: v["p90_us"] for k, v in stats.items()}
    ratios = {
        "osqp handle/raw (median)": med["osqp_handle"] / med["osqp_raw"],
        "osqp handle/raw (p90)": p90["osqp_handle"] / p90["osqp_raw"],
        "proxqp_sparse handle/raw (median)": med["pxs_handle"] / med["pxs_raw"],
        "proxqp_sparse handle/raw (p90)": p90["pxs_handle"] / p90["pxs_raw"],
        "proxqp dense handle/raw (median)": med["pxd_handle"] / med["pxd_raw"],
        "proxqp dense handle/raw (p90)": p90["pxd_handle"] / p90["pxd_raw"],
        "osqp handle/raw (median of paired per-sample ratios)": paired("osqp"),
        "proxqp_sparse handle/raw (median of paired per-sample ratios)": paired("pxs"),
        "proxqp dense handle/raw (median of paired per-sample ratios)": paired("pxd"),
        "qpsolvers(osqp)/osqp handle (median)": med["qpsolvers_osqp"] / med["osqp_handle"],
        "qpsolvers(proxqp)/proxqp_sparse handle (median)": med["qpsolvers_proxqp"] / med["pxs_handle"],
        "qpsolvers(proxqp)/proxqp dense handle (median)": med["qpsolvers_proxqp"] / med["pxd_handle"],
    }
    return {
        "problem": {
            "n": n,
            "n_eq": n_eq,
            "n_in": n_in,
            "n_box": n,
            "nnz_P": int(P.nnz),
            "nnz_A": int(A.nnz),
            "nnz_C": int(C.nnz),
        },
        "samples": samples,
        "qpsolvers_samples": n_qps,
        "eps": EPS,
        "timings": stats,
        "ratios": ratios,
        "osqp_iterations_median": {k: float(np.median(v)) for k, v in iters.items()},
        "max_abs_x_difference_handle_vs_raw": maxdiff,
        "platform": {
            "python": platform.python_version(),
            "machine": platform.machine(),
            "osqp": osqp.__version__,
            "qpsolvers": qpsolvers.__version__,
        },
    }


def _lines(res: dict, quick: bool) -> list[str]:
    pr = res["problem"]
    lines = [
        (
            f"MPC QP: n = {pr['n']} variables, {pr['n_eq']} equalities, {pr['n_in']} two-sided rows, "
            f"{pr['n_box']} bounds (nnz P/A/C = {pr['nnz_P']}/{pr['nnz_A']}/{pr['nnz_C']}); "
            f"q, b, l, u, lb, ub change every sample; eps_abs = eps_rel = {res['eps']}; "
            f"{res['samples']} samples ({res['qpsolvers_samples']} for qpsolvers), warm started, "
            "one block per solver, raw and handle alternating per sample (order alternating too). "
            "Raw loops get pre-stacked vectors (strict for the handle)."
        ),
        "",
        "| variant | median [us] | p90 [us] |",
        "| --- | ---: | ---: |",
    ]
    names = {
        "osqp_raw": "OSQP raw update+solve",
        "osqp_handle": "handle osqp",
        "pxs_raw": "ProxQP sparse raw",
        "pxs_handle": "handle proxqp_sparse",
        "pxd_raw": "ProxQP dense raw",
        "pxd_handle": "handle proxqp (dense)",
        "qpsolvers_osqp": "qpsolvers.solve_qp(osqp)",
        "qpsolvers_proxqp": "qpsolvers.solve_qp(proxqp)",
    }
    for key, label in names.items():
        v = res["timings"][key]
        lines.append(f"| {label} | {v['median_us']:.1f} | {v['p90_us']:.1f} |")
    lines += ["", "| ratio | value | target |", "| --- | ---: | --- |"]
    for key, val in res["ratios"].items():
        target = "<= 1.2" if "handle/raw" in key else ">= 5"
        lines.append(f"| {key} | {val:.3f} | {target} |")
    lines += [
        "",
        (
            f"Median OSQP iterations raw/handle: {res['osqp_iterations_median']}; "
            f"max |x_handle - x_raw|: {res['max_abs_x_difference_handle_vs_raw']}."
        ),
        "",
        f"Platform: {res['platform']}",
        "",
        (
            "Notes: the machine is shared (2 cores, other jobs running), so absolute times "
            "drift between runs; the paired per-sample ratio is the most stable figure. "
            "The handle's fixed cost per update+solve is Python work: a float64 copy of each "
            "given vector (callers may reuse their buffers; earlier solutions keep their "
            "data), one screen per vector (ndarray.dot for finiteness of q/b, one "
            "count_nonzero(l <= u) per bound pair, which also catches NaN), the solution "
            "object and copies of x/y/z. Measured with ProxSuite stubbed out it is ~12 us "
            "with warm caches, but every operation costs 2-3x more right after a solve has "
            "flushed the caches. ProxSuite's result vectors are read through numpy views of "
            "its buffers cached at setup (attribute access through the bindings was the "
            "largest cold-cache cost). Dense ProxQP is the tightest case (raw update+solve "
            "~130-140 us here); on tiny QPs (force allocation, n = 4) the ratio is larger."
        ),
        "",
    ]
    lines += [f"Regenerate: `shoulder-opt bench --set qp-layer{' --quick' if quick else ''}`."]
    return lines


def run(out_dir: Path, quick: bool = False) -> SpeedReport:
    """Measure, write ``<out_dir>/qp_layer[_quick].{md,json}`` and print the ratios."""
    res = measure(300 if quick else 2000)
    for key, val in res["ratios"].items():
        print(f"{key:62s} {val:7.3f}")
    for key, val in res["timings"].items():
        print(f"{key:20s} median {val['median_us']:8.1f} us   p90 {val['p90_us']:8.1f} us")
    print("max |dx| handle vs raw:", res["max_abs_x_difference_handle_vs_raw"])
    return write_benchmark_report(out_dir, NAME, quick, "QP layer benchmark", _lines(res, quick), res, res["ratios"])
