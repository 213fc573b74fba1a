"""Closed-form forward kinematics of the Hydraulic Shoulder (paper section 3.2, erratum 3).

The four squared lengths of eq. (16) are linear in ``u = (1, c2, c1 s2, X, s2 s3)`` with
``X = s1 c3 - c1 c2 s3``; the four sign combinations (a Hadamard transform) isolate them:

    l1^2 + l2^2 + l3^2 + l4^2 = 4 k1 + 4 k5 s2 s3
    l1^2 + l2^2 - l3^2 - l4^2 = 4 k2 c2                  (eq. 20)
    l1^2 - l2^2 - l3^2 + l4^2 = 4 k3 c1 s2               (eq. 25)
    l1^2 - l2^2 + l3^2 - l4^2 = 4 k4 X                   (the paper's missing fourth)

``s2 > 0`` is taken without loss of generality (``(t1, t2, t3) -> (t1 + pi, -t2, t3 + pi)`` is
the same rotation). The signs of ``s1`` and ``c3`` give four candidates; each is checked against
all four measured lengths through eq. (16). For exact data two candidates fit exactly: the pose
and its mirror image in the base plane (``p_z < 0``, outside the workspace); the other two fit
only where ``s1 c3 = 0``, which inside the workspace happens at ``c3 = 0`` (both signs of
``c3`` coincide there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shoulder_opt import _numba
from shoulder_opt._validation import as_vector_or_batch
from shoulder_opt.errors import InputError, KinematicsError

#: below this |cos(theta_3)| the square root of eq. (23) loses precision (error ~ eps / c3);
#: there c3 comes from the fourth combination instead, linear in c3: X + c1 c2 s3 = s1 c3.
_FOLD = 1e-4
#: samples per pass of the batch closed form (keeps the temporaries in cache)
_CHUNK = 8192
#: buffer length and failure codes of the compiled kernel (:mod:`shoulder_opt.kinematics._jit`)
FK_LEN, FK_SINGULAR, FK_NO_BRANCH, FK_BAD_INPUT = 26, -1.0, -2.0, -3.0
_KERNEL_MODULE = "shoulder_opt.kinematics._jit"
#: eq. (16) row signs on (k2 c2, k3 c1s2, k4 X) per leg.
_SIGNS = ((1.0, 1.0, 1.0), (1.0, -1.0, -1.0), (-1.0, -1.0, 1.0), (-1.0, 1.0, -1.0))


@dataclass(frozen=True)
class ForwardKinematicsResult:
    """Result of the closed-form forward kinematics for one set of lengths.

    Attributes:
        angles: best branch, ZYX angles. Shape (3,) [rad].
        candidates: every branch that fits the four lengths within ``tol``, best first
            (inside the workspace first, then above the base plane, then by residual).
            Shape (k, 3) [rad], k >= 1.
        candidate_residuals: residual of each candidate. Shape (k,) [m].
        residual: ``max_i |l_i(angles) - l_i|`` of the best branch [m].
        in_workspace: whether the best branch lies inside the workspace.
        dh: passive-leg D-H angles of the best branch. Shape (3,) [rad].
    """

    angles: np.ndarray
    candidates: np.ndarray
    candidate_residuals: np.ndarray
    residual: float
    in_workspace: bool
    dh: np.ndarray


@dataclass(frozen=True)
class BatchForwardKinematicsResult:
    """Result of :func:`forward_kinematics_batch` over N sets of lengths.

    Attributes:
        angles: best branch per sample (NaN where ``valid`` is False). Shape (N, 3) [rad].
        residual: residual of that branch (NaN where invalid). Shape (N,) [m].
        valid: a branch fits within ``tol``. Shape (N,) bool.
        in_workspace: the chosen branch is inside the workspace. Shape (N,) bool.
        candidates: the four sign branches of ``(s1, c3)``, NaN where a branch is not real or does
            not fit within ``tol``. Shape (N, 4, 3) [rad].
        candidate_residuals: their residuals (inf where not real). Shape (N, 4) [m].
    """

    angles: np.ndarray
    residual: np.ndarray
    valid: np.ndarray
    in_workspace: np.ndarray
    candidates: np.ndarray
    candidate_residuals: np.ndarray


def _check_tol(tol: float) -> float:
    tol = float(tol)
    if not (math.isfinite(tol) and tol > 0):
        raise InputError(f"tol must be a positive residual bound [m], got {tol}")
    return tol


def scalar_branches(k, l1: float, l2: float, l3: float, l4: float):
    """Every real sign branch of the closed form for one set of lengths [m] (the shared kernel of
    :func:`forward_kinematics` and of the estimator).

    Args:
        k: ``(k1, ..., k5)`` of eq. (17).
    Returns:
        ``None`` at the D-H singularity ``sin(theta_2) = 0`` (or beyond: ``|cos(theta_2)| >= 1``),
        else ``(c1, c2, s2, branches, out_of_range)``: ``branches`` lists ``(residual [m], s1, s3,
        c3)`` for each distinct branch with positive squared lengths (``s2 > 0`` throughout);
        ``out_of_range`` names the cosines that noise pushed past 1 and that were clipped.
    """
    k1, k2, k3, k4, k5 = k
    q1, q2, q3, q4 = l1 * l1, l2 * l2, l3 * l3, l4 * l4
    c2_raw = (q1 + q2 - q3 - q4) / (4.0 * k2)
    c2 = 1.0 if c2_raw > 1.0 else (-1.0 if c2_raw < -1.0 else c2_raw)
    s2 = math.sqrt(1.0 - c2 * c2)
    if s2 < 1e-12:
        return None
    s3 = ((q1 + q2 + q3 + q4) * 0.25 - k1) / k5 / s2
    c1 = (q1 - q2 - q3 + q4) / (4.0 * k3) / s2
    X = (q1 - q2 + q3 - q4) / (4.0 * k4)
    # noise near a fold (sin(theta_3) -> 1 happens inside the workspace) can push these past 1:
    # clip, and let the residual check on all four lengths judge the clipped branch
    out_of_range = [f"{name} = {v:.6g}" for name, v in (("cos(theta_2)", c2_raw), ("sin(theta_3)", s3), ("cos(theta_1)", c1))
                    if abs(v) > 1.0]
    s3 = 1.0 if s3 > 1.0 else (-1.0 if s3 < -1.0 else s3)
    c1 = 1.0 if c1 > 1.0 else (-1.0 if c1 < -1.0 else c1)
    c3m = math.sqrt(1.0 - s3 * s3)
    s1m = math.sqrt(1.0 - c1 * c1)
    fold = c3m < _FOLD and s1m > 1e-12  # both signs of c3 merge: c3 from the linear fourth combination
    u1, u2 = k2 * c2, k3 * c1 * s2
    base = k1 + k5 * s2 * s3  # k1 + u4, the same for every branch away from the fold
    branches = []
    for s1 in ((s1m, -s1m) if s1m > 0.0 else (0.0,)):
        for c3 in ((c3m, -c3m) if c3m > 0.0 and not fold else (c3m,)):
            s3b, b = s3, base
            if fold:
                c3 = (X + c1 * c2 * s3) / s1
                norm = math.hypot(s3, c3)
                s3b, c3 = s3 / norm, c3 / norm
                b = k1 + k5 * s2 * s3b
            # eq. (16) with this branch's trigonometric values, checked against all four lengths
            u3 = k4 * (s1 * c3 - c1 * c2 * s3b)
            sq1, sq2, sq3, sq4 = b + u1 + u2 + u3, b + u1 - u2 - u3, b - u1 - u2 + u3, b - u1 + u2 - u3
            if sq1 <= 0.0 or sq2 <= 0.0 or sq3 <= 0.0 or sq4 <= 0.0:
                continue
            res = max(abs(math.sqrt(sq1) - l1), abs(math.sqrt(sq2) - l2), abs(math.sqrt(sq3) - l3), abs(math.sqrt(sq4) - l4))
            branches.append((res, s1, s3b, c3))
    return c1, c2, s2, branches, out_of_range


def compiled_kernels():
    """The compiled closed-form kernel module, or None (numba missing or disabled; see
    :mod:`shoulder_opt._numba`). The first call compiles it (a few seconds, once) or loads the
    on-disk cache; :class:`~shoulder_opt.kinematics.robot.HydraulicShoulder` ``warm_up()`` does
    it ahead of a control loop."""
    return _numba.load(_KERNEL_MODULE)


def forward_kinematics(robot, lengths, tol: float = 1e-6) -> ForwardKinematicsResult:
    """All real branches of the closed-form forward kinematics for one set of four lengths.

    Args:
        robot: :class:`~shoulder_opt.kinematics.robot.HydraulicShoulder`.
        lengths: Shape (4,) [m], finite and positive.
        tol: a candidate is valid when its residual ``max_i |l_i(candidate) - l_i|`` is at most
            this [m]. Raise it for noisy data, or use the least-squares estimate.
    Raises:
        KinematicsError: non-finite or non-positive lengths, or no real branch within ``tol``.
    """
    if tol != 1e-6:
        tol = _check_tol(tol)
    if (type(lengths) is tuple or type(lengths) is list) and len(lengths) == 4 and all(type(x) is float for x in lengths):
        lengths = np.array(lengths)  # four Python floats (the estimator's form): the fast paths below
    if type(lengths) is np.ndarray and lengths.shape == (4,) and lengths.dtype == np.float64:
        kernels = compiled_kernels()
        if kernels is not None:  # compiled fast path; failures re-run below for the error message
            try:
                buf = kernels.forward_kinematics(lengths, robot._k_array, tol, robot.geometry.workspace_limit + 1e-12)
            except TypeError:  # e.g. a read-only array: the Python path takes it
                buf = None
            if buf is not None and buf[1] == 0.0:
                m = int(buf[0])
                return ForwardKinematicsResult(buf[2:5], buf[2:2 + 3 * m].reshape(m, 3), buf[14:14 + m],
                                               float(buf[14]), bool(buf[25] == 1.0), buf[22:25])
        l1, l2, l3, l4 = lengths.tolist()  # fast path for controllers
        if not math.isfinite(l1 + l2 + l3 + l4):
            raise KinematicsError(f"lengths must be finite [m], got {[l1, l2, l3, l4]}")
    else:
        l, single = as_vector_or_batch(lengths, 4, "lengths", "m", error=KinematicsError)
        if not single:
            raise KinematicsError(
                f"lengths must have shape (4,) [m] for forward_kinematics, got {np.shape(lengths)}; "
                "use forward_kinematics_batch"
            )
        l1, l2, l3, l4 = l[0].tolist()
    if min(l1, l2, l3, l4) <= 0.0:
        raise KinematicsError(f"lengths must be positive [m], got {[l1, l2, l3, l4]}")
    br = scalar_branches(robot._k, l1, l2, l3, l4)
    if br is None:
        raise KinematicsError(
            f"lengths {[l1, l2, l3, l4]} m have no real forward kinematics: cos(theta_2) = "
            f"{(l1 * l1 + l2 * l2 - l3 * l3 - l4 * l4) / (4.0 * robot._k[1]):.6g} must lie inside (-1, 1) (eq. 20)"
        )
    c1, c2, s2, branches, out_of_range = br
    limit = robot.geometry.workspace_limit + 1e-12
    found = []
    for res, s1, s3b, c3 in branches:
        if res > tol:
            continue
        # ZYX angles from the entries of eq. (7)
        r31 = s1 * c2 * c3 - c1 * s3b
        ty = -math.asin(1.0 if r31 > 1.0 else (-1.0 if r31 < -1.0 else r31))
        tx = math.atan2(-s1 * c2 * s3b - c1 * c3, s1 * s2)
        tz = math.atan2(-s2 * c3, c1 * c2 * c3 + s1 * s3b)
        outside = abs(tx) > limit or abs(ty) > limit or abs(tz) > limit
        found.append((outside, tx, ty, tz, res, s1, s3b, c3))
    if not found:
        if out_of_range:
            raise KinematicsError(
                f"lengths {[l1, l2, l3, l4]} m have no real forward kinematics: {', '.join(out_of_range)} "
                f"must lie in [-1, 1] (eqs. 20-25), and clipped they miss the lengths by more than tol = {tol:g} m"
            )
        raise KinematicsError(
            f"lengths {[l1, l2, l3, l4]} m have no branch consistent with all four legs within tol = {tol:g} m "
            "(inconsistent or noisy lengths: raise tol or use forward_kinematics_lsq)"
        )
    if len(found) > 1:  # inside the workspace first, then above the base plane (s1 > 0), then residual
        found.sort(key=lambda f: (f[0], f[5] < 0.0, f[4]))
    best = found[0]
    return ForwardKinematicsResult(
        angles=np.array(best[1:4]),
        candidates=np.array([f[1:4] for f in found]),
        candidate_residuals=np.array([f[4] for f in found]),
        residual=best[4],
        in_workspace=not best[0],
        dh=np.array((math.atan2(best[5], c1), math.atan2(s2, c2), math.atan2(best[6], best[7]))),
    )


def forward_kinematics_batch(robot, lengths, tol: float = 1e-6, on_failure: str = "raise") -> BatchForwardKinematicsResult:
    """Vectorised closed-form forward kinematics over N sets of lengths (same branches and
    choice as :func:`forward_kinematics`).

    Args:
        robot: :class:`~shoulder_opt.kinematics.robot.HydraulicShoulder`.
        lengths: Shape (N, 4) or (4,) [m].
        tol: residual bound for a valid branch [m].
        on_failure: ``"raise"`` raises :class:`KinematicsError` naming the first failing samples;
            ``"mask"`` returns NaN angles with ``valid = False`` there.
    """
    tol = _check_tol(tol)
    if on_failure not in ("raise", "mask"):
        raise InputError(f"on_failure must be 'raise' or 'mask', got {on_failure!r}")
    l, _ = as_vector_or_batch(lengths, 4, "lengths", "m", error=KinematicsError)
    n = len(l)
    angles, residual = np.empty((n, 3)), np.empty(n)
    valid, in_ws = np.empty(n, dtype=bool), np.empty(n, dtype=bool)
    cand, res = np.empty((n, 4, 3)), np.empty((n, 4))
    # chunks that stay in cache: ~2x faster than one pass over 1e5 samples
    for i in range(0, n, _CHUNK):
        sl = slice(i, i + _CHUNK)
        angles[sl], residual[sl], valid[sl], in_ws[sl], cand[sl], res[sl] = _batch_core(robot, l[sl], tol)
    if on_failure == "raise" and not np.all(valid):
        bad = np.flatnonzero(~valid)
        raise KinematicsError(
            f"{bad.size} of {n} length sets have no real branch within tol = {tol:g} m "
            f"(first at indices {bad[:5].tolist()}, e.g. lengths {l[bad[0]].tolist()} m)"
        )
    return BatchForwardKinematicsResult(
        angles=angles,
        residual=residual,
        valid=valid,
        in_workspace=in_ws,
        candidates=cand,
        candidate_residuals=res,
    )


def _batch_core(robot, l: np.ndarray, tol: float):
    """Closed form for one chunk of validated lengths (n, 4)."""
    k1, k2, k3, k4, k5 = robot._k
    q = l * l
    q1, q2, q3, q4 = q.T
    positive = np.all(l > 0.0, axis=1)
    c2 = (q1 + q2 - q3 - q4) / (4.0 * k2)
    s2s3 = ((q1 + q2 + q3 + q4) * 0.25 - k1) / k5
    c1s2 = (q1 - q2 - q3 + q4) / (4.0 * k3)
    real = positive.copy()
    c2 = np.clip(c2, -1.0, 1.0)
    s2 = np.sqrt(1.0 - c2 * c2)
    real &= s2 >= 1e-12
    s2_safe = np.where(real, s2, 1.0)
    s3 = s2s3 / s2_safe
    c1 = c1s2 / s2_safe
    s3 = np.clip(s3, -1.0, 1.0)  # clipped branches are judged by their residual, as in the scalar path
    c1 = np.clip(c1, -1.0, 1.0)
    c3m = np.sqrt(1.0 - s3 * s3)
    s1m = np.sqrt(1.0 - c1 * c1)
    sg1 = np.array([1.0, 1.0, -1.0, -1.0])
    sg3 = np.array([1.0, -1.0, 1.0, -1.0])
    X = (q1 - q2 + q3 - q4) / (4.0 * k4)
    s1 = s1m[:, None] * sg1  # (N, 4 branches)
    c3 = c3m[:, None] * sg3
    c1b, c2b, s2b, s3b = c1[:, None], c2[:, None], s2[:, None], np.broadcast_to(s3[:, None], s1.shape)
    fold = (c3m[:, None] < _FOLD) & (s1m[:, None] > 1e-12)
    if np.any(fold):  # near the fold both signs merge: c3 from the linear fourth combination
        c3_lin = (X[:, None] + c1b * c2b * s3b) / np.where(fold, s1, 1.0)
        norm = np.hypot(s3b, c3_lin)
        s3b = np.where(fold, s3b / norm, s3b)
        c3 = np.where(fold, c3_lin / norm, c3)
    u1 = k2 * c2b
    u2 = k3 * c1b * s2b
    u3 = k4 * (s1 * c3 - c1b * c2b * s3b)
    u4 = k5 * s2b * s3b
    res = np.zeros(s1.shape)
    for i, (a, b, c) in enumerate(_SIGNS):
        sq = k1 + a * u1 + b * u2 + c * u3 + u4
        err = np.abs(np.sqrt(np.maximum(sq, 0.0)) - l[:, i : i + 1])
        res = np.maximum(res, np.where(sq > 0.0, err, np.inf))
    res = np.where(real[:, None], res, np.inf)
    ok = res <= tol
    # ZYX angles (eq. 7 entries) only for the branches that fit: trig dominates the cost
    rows_ok, br_ok = np.nonzero(ok)
    S1, C3, S3 = s1[rows_ok, br_ok], c3[rows_ok, br_ok], s3b[rows_ok, br_ok]
    C1, C2, S2 = c1[rows_ok], c2[rows_ok], s2[rows_ok]
    cand = np.full(s1.shape + (3,), np.nan)
    cand[rows_ok, br_ok, 0] = np.arctan2(-S1 * C2 * S3 - C1 * C3, S1 * S2)
    cand[rows_ok, br_ok, 1] = -np.arcsin(np.clip(S1 * C2 * C3 - C1 * S3, -1.0, 1.0))
    cand[rows_ok, br_ok, 2] = np.arctan2(-S2 * C3, C1 * C2 * C3 + S1 * S3)
    limit = robot.geometry.workspace_limit + 1e-12
    with np.errstate(invalid="ignore"):
        inside = np.all(np.abs(cand) <= limit, axis=-1)
    # rank: valid & inside first, then above the base plane (s1 > 0), then by residual
    key = np.where(ok, res, np.inf) + np.where(ok & ~inside, 2e6, 0.0) + np.where(ok & (s1 < 0.0), 1e6, 0.0)
    best = np.argmin(key, axis=1)
    rows = np.arange(len(l))
    valid = ok[rows, best]
    angles = cand[rows, best]
    return angles, np.where(valid, res[rows, best], np.nan), valid, valid & inside[rows, best], cand, res
