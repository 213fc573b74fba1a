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

One numba kernel, :func:`branches_into`, computes the branches of one set of lengths; the single
call, the batch and the least-squares start point (:mod:`shoulder_opt.kinematics.least_squares`)
all use it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numba
import numpy as np

from shoulder_opt._validation import as_finite_scalar, as_vector_or_batch, real_array
from shoulder_opt.errors import InputError, KinematicsError
from shoulder_opt.geometry import ShoulderGeometry
from shoulder_opt.so3 import dh_rotation_into


class ShoulderModel(Protocol):
    """What the forward kinematics reads from a :class:`~shoulder_opt.kinematics.robot.HydraulicShoulder`."""

    @property
    def geometry(self) -> ShoulderGeometry: ...
    @property
    def closed_form_constants(self) -> np.ndarray: ...
    @property
    def moving_points(self) -> np.ndarray: ...
    @property
    def base_points(self) -> np.ndarray: ...


def model_constants(robot: ShoulderModel) -> tuple[np.ndarray, float]:
    """``(closed_form_constants, workspace_limit + 1e-12)`` of ``robot``; :class:`InputError` for
    anything that is not a robot (the module functions take it first, so a swapped argument shows
    up here rather than as an AttributeError)."""
    try:
        return robot.closed_form_constants, robot.geometry.workspace_limit + 1e-12
    except AttributeError:
        raise InputError(
            f"robot must be a HydraulicShoulder (or have its geometry, closed_form_constants, moving_points "
            f"and base_points), got {type(robot).__name__} {robot!r:.60}"
        ) from None


__all__ = [
    "BatchForwardKinematicsResult",
    "ForwardKinematicsResult",
    "branch_rotation_into",
    "branches_into",
    "forward_kinematics",
    "forward_kinematics_batch",
]

#: below this |cos(theta_3)| the square root of eq. (23) loses precision (error ~ eps / c3);
#: there c3 comes from the fourth combination instead, linear in c3: X + c1 c2 s3 = s1 c3.
FOLD = 1e-4
#: columns of the branch table filled by :func:`branches_into`
B_RES, B_S1, B_S3, B_C3, B_TX, B_TY, B_TZ, B_OUTSIDE = range(8)
#: failure codes of :func:`forward_kinematics_into`
FK_OK, FK_SINGULAR, FK_NO_BRANCH, FK_BAD_INPUT = 0, -1, -2, -3

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@dataclass(frozen=True, slots=True, eq=False)
class ForwardKinematicsResult:
    """Result of the closed-form forward kinematics for one set of lengths (frozen; its arrays are
    read-only views of one buffer owned by the result).

    Stored fields:
        data: the kernel's output (read-only; layout of :func:`forward_kinematics_into`).
        count: number of fitting branches k >= 1.

    Properties:
        angles: best branch, ZYX angles. Shape (3,) [rad].
        candidates: every branch that fits the four lengths within ``tol``, best first
            (inside the workspace first, then above the base plane, then by residual).
            Shape (k, 3) [rad].
        candidate_residuals: residual of each candidate. Shape (k,) [m].
        residual: ``max_i |l_i(angles) - l_i|`` of the best branch [m].
        in_workspace: whether the best branch lies inside the workspace.
        dh: passive-leg D-H angles of the best branch. Shape (3,) [rad].

    Two stored fields rather than six: a controller calls this every sample, and a frozen
    dataclass pays per stored field.
    """

    data: np.ndarray
    count: int

    def __repr__(self) -> str:
        return (
            f"ForwardKinematicsResult(angles={self.angles.tolist()}, residual={self.residual:.3g}, "
            f"in_workspace={self.in_workspace}, candidates={self.count})"
        )

    @property
    def angles(self) -> np.ndarray:
        return self.data[1:4]

    @property
    def candidates(self) -> np.ndarray:
        return self.data[1 : 1 + 3 * self.count].reshape(self.count, 3)

    @property
    def candidate_residuals(self) -> np.ndarray:
        return self.data[13 : 13 + self.count]

    @property
    def residual(self) -> float:
        return float(self.data[13])

    @property
    def in_workspace(self) -> bool:
        return bool(self.data[20] == 1.0)

    @property
    def dh(self) -> np.ndarray:
        return self.data[17:20]


@dataclass(frozen=True)
class BatchForwardKinematicsResult:
    """Result of :func:`forward_kinematics_batch` over N sets of lengths.

    Attributes:
        angles: best branch per sample (NaN where ``valid`` is False). Shape (N, 3) [rad].
        residual: residual of that branch (NaN where invalid). Shape (N,) [m].
        valid: a branch fits within ``tol``. Shape (N,) bool.
        in_workspace: the chosen branch is inside the workspace. Shape (N,) bool.
        candidates: the four sign branches of ``(s1, c3)`` in the order ``(+, +), (+, -), (-, +),
            (-, -)``; NaN where a branch is not real (or coincides with an earlier one: at
            ``s1 = 0`` and at the fold ``c3 ~ 0``) or does not fit within ``tol``. Shape (N, 4, 3) [rad].
        candidate_residuals: their residuals (inf where not real). Shape (N, 4) [m].
    """

    angles: np.ndarray
    residual: np.ndarray
    valid: np.ndarray
    in_workspace: np.ndarray
    candidates: np.ndarray
    candidate_residuals: np.ndarray


# ------------------------------------------------------------------------------------ kernels
@_jit
def _clip1(v: float) -> float:
    return 1.0 if v > 1.0 else (max(v, -1.0))


@_jit
def combinations(l0: float, l1: float, l2: float, l3: float, k: np.ndarray) -> tuple[float, float, float, float]:
    """``(c2, s2 s3, c1 s2, X)`` from the four sign combinations of eq. (16) (unclipped)."""
    q1, q2, q3, q4 = l0 * l0, l1 * l1, l2 * l2, l3 * l3
    return (
        (q1 + q2 - q3 - q4) / (4.0 * k[1]),
        ((q1 + q2 + q3 + q4) * 0.25 - k[0]) / k[4],
        (q1 - q2 - q3 + q4) / (4.0 * k[2]),
        (q1 - q2 + q3 - q4) / (4.0 * k[3]),
    )


@_jit
def branches_into(
    l0: float,
    l1: float,
    l2: float,
    l3: float,
    k: np.ndarray,
    tol: float,
    limit: float,
    B: np.ndarray,
    order: np.ndarray,
) -> tuple[int, float, float, float]:
    """Every sign branch of the closed form for lengths ``l0..l3`` [m] (positive, finite).

    Args:
        k: ``(k1, ..., k5)`` of eq. (17). Shape (5,).
        tol: branches with residual ``max_i |l_i(branch) - l_i|`` above this [m] get no angles.
        limit: workspace limit [rad] for the ``outside`` flag.
        B: (4, 8) table, row ``2 i1 + i3`` for ``s1 = (+, -)[i1] s1m``, ``c3 = (+, -)[i3] c3m``;
            columns ``B_RES`` (inf where not real or coinciding with an earlier row), ``B_S1``,
            ``B_S3``, ``B_C3``, and for rows within ``tol`` the ZYX angles ``B_TX..B_TZ`` [rad]
            and ``B_OUTSIDE`` (1.0 outside the workspace cube).
        order: (4,) int: the rows within ``tol``, best first (inside the workspace, then above the
            base plane ``s1 >= 0``, then by residual; stable).
    Returns:
        ``(count within tol, c1, c2, s2)``; count -1 at the D-H singularity ``sin(theta_2) = 0``.
        Cosines that noise pushed past 1 are clipped: the residual judges the clipped branch.
    """
    for i in range(4):
        for j in range(8):
            B[i, j] = math.nan
        B[i, B_RES] = math.inf
    c2_raw, s2s3, c1s2, X = combinations(l0, l1, l2, l3, k)
    c2 = _clip1(c2_raw)
    s2 = math.sqrt(1.0 - c2 * c2)
    if s2 < 1e-12:
        return -1, math.nan, c2, s2
    s3 = _clip1(s2s3 / s2)
    c1 = _clip1(c1s2 / s2)
    c3m = math.sqrt(1.0 - s3 * s3)
    s1m = math.sqrt(1.0 - c1 * c1)
    fold = c3m < FOLD and s1m > 1e-12  # both signs of c3 merge: c3 from the linear fourth combination
    k1, k2, k3, k4, k5 = k[0], k[1], k[2], k[3], k[4]
    u1, u2 = k2 * c2, k3 * c1 * s2
    base = k1 + k5 * s2 * s3  # k1 + u4, the same for every branch away from the fold
    n1 = 2 if s1m > 0.0 else 1
    n3 = 2 if (c3m > 0.0 and not fold) else 1
    m = 0
    for i1 in range(n1):
        s1 = s1m if i1 == 0 else -s1m
        for i3 in range(n3):
            c3 = c3m if i3 == 0 else -c3m
            s3b, b = s3, base
            if fold:
                c3 = (X + c1 * c2 * s3) / s1
                norm = math.hypot(s3, c3)
                s3b, c3 = s3 / norm, c3 / norm
                b = k1 + k5 * s2 * s3b
            # eq. (16) with this branch's trigonometric values, checked against all four lengths
            u3 = k4 * (s1 * c3 - c1 * c2 * s3b)
            sq1, sq2, sq3, sq4 = b + u1 + u2 + u3, b + u1 - u2 - u3, b - u1 - u2 + u3, b - u1 + u2 - u3
            # not all positive (or NaN, from lengths whose squares overflow): no real branch
            if not (sq1 > 0.0 and sq2 > 0.0 and sq3 > 0.0 and sq4 > 0.0):
                continue
            row = 2 * i1 + i3
            res = max(
                abs(math.sqrt(sq1) - l0), abs(math.sqrt(sq2) - l1), abs(math.sqrt(sq3) - l2), abs(math.sqrt(sq4) - l3)
            )
            B[row, B_RES], B[row, B_S1], B[row, B_S3], B[row, B_C3] = res, s1, s3b, c3
            if not res <= tol:  # NaN fails too
                continue
            # ZYX angles from the entries of eq. (7)
            tx = math.atan2(-s1 * c2 * s3b - c1 * c3, s1 * s2)
            ty = -math.asin(_clip1(s1 * c2 * c3 - c1 * s3b))
            tz = math.atan2(-s2 * c3, c1 * c2 * c3 + s1 * s3b)
            outside = 1.0 if (abs(tx) > limit or abs(ty) > limit or abs(tz) > limit) else 0.0
            B[row, B_TX], B[row, B_TY], B[row, B_TZ], B[row, B_OUTSIDE] = tx, ty, tz, outside
            neg = s1 < 0.0
            pos = m  # stable insertion by (outside, s1 < 0, residual)
            while pos > 0:
                p = order[pos - 1]
                o, pn, pr = B[p, B_OUTSIDE], B[p, B_S1] < 0.0, B[p, B_RES]
                if outside < o or (outside == o and (neg < pn or (neg == pn and res < pr))):
                    order[pos] = p
                    pos -= 1
                else:
                    break
            order[pos] = row
            m += 1
    return m, c1, c2, s2


@_jit
def branch_rotation_into(B: np.ndarray, row: int, c1: float, c2: float, s2: float, out: np.ndarray) -> None:
    """Rotation (3, 3) of branch ``row`` of a table filled by :func:`branches_into` (eq. 7)."""
    s1, s3, c3 = B[row, B_S1], B[row, B_S3], B[row, B_C3]
    dh_rotation_into(c1, s1, c2, s2, c3, s3, out)


@_jit
def forward_kinematics_into(lengths: np.ndarray, k: np.ndarray, tol: float, limit: float, out: np.ndarray) -> int:
    """Closed form for one set of lengths (4,) [m]: fills ``out`` (21,) with the number of
    candidates ``[0]``, their ZYX angles best first ``[1:13]`` [rad], residuals ``[13:17]`` [m],
    the D-H angles of the best ``[17:20]`` [rad] and ``[20]`` = 1.0 when it is inside the
    workspace. Returns ``FK_OK`` or a failure code (``FK_BAD_INPUT``: not finite and positive)."""
    l0, l1, l2, l3 = lengths[0], lengths[1], lengths[2], lengths[3]
    if not (l0 > 0.0 and l1 > 0.0 and l2 > 0.0 and l3 > 0.0 and l0 + l1 + l2 + l3 < math.inf):
        return FK_BAD_INPUT
    B = np.empty((4, 8))
    order = np.empty(4, dtype=np.int64)
    m, c1, c2, s2 = branches_into(l0, l1, l2, l3, k, tol, limit, B, order)
    if m < 0:
        return FK_SINGULAR
    if m == 0:
        return FK_NO_BRANCH
    out[0] = m
    for i in range(m):
        row = order[i]
        out[1 + 3 * i], out[2 + 3 * i], out[3 + 3 * i] = B[row, B_TX], B[row, B_TY], B[row, B_TZ]
        out[13 + i] = B[row, B_RES]
    best = order[0]
    out[17] = math.atan2(B[best, B_S1], c1)
    out[18] = math.atan2(s2, c2)
    out[19] = math.atan2(B[best, B_S3], B[best, B_C3])
    out[20] = 1.0 - B[best, B_OUTSIDE]
    return FK_OK


@_jit
def forward_kinematics_batch_into(
    L: np.ndarray,
    k: np.ndarray,
    tol: float,
    limit: float,
    angles: np.ndarray,
    residual: np.ndarray,
    valid: np.ndarray,
    inside: np.ndarray,
    cand: np.ndarray,
    res: np.ndarray,
) -> None:
    """:func:`branches_into` over finite lengths L (N, 4) [m]; fills the fields of
    :class:`BatchForwardKinematicsResult` (non-positive lengths: invalid samples)."""
    B = np.empty((4, 8))
    order = np.empty(4, dtype=np.int64)
    for n in range(L.shape[0]):
        l0, l1, l2, l3 = L[n, 0], L[n, 1], L[n, 2], L[n, 3]
        m = 0
        if l0 > 0.0 and l1 > 0.0 and l2 > 0.0 and l3 > 0.0:
            m = branches_into(l0, l1, l2, l3, k, tol, limit, B, order)[0]
        else:
            for i in range(4):
                B[i, B_RES] = math.inf
                B[i, B_TX] = B[i, B_TY] = B[i, B_TZ] = math.nan
        for i in range(4):
            res[n, i] = B[i, B_RES]
            cand[n, i, 0], cand[n, i, 1], cand[n, i, 2] = B[i, B_TX], B[i, B_TY], B[i, B_TZ]
        if m > 0:
            best = order[0]
            angles[n, 0], angles[n, 1], angles[n, 2] = B[best, B_TX], B[best, B_TY], B[best, B_TZ]
            residual[n] = B[best, B_RES]
            valid[n] = True
            inside[n] = B[best, B_OUTSIDE] == 0.0
        else:
            angles[n, 0] = angles[n, 1] = angles[n, 2] = residual[n] = math.nan
            valid[n] = inside[n] = False


# ------------------------------------------------------------------------------- public API
def check_tol(tol: float) -> float:
    """``tol`` as a positive finite float [m], else :class:`InputError`."""
    t = as_finite_scalar(tol, "tol", "m")
    if not t > 0:
        raise InputError(f"tol must be a positive residual bound [m], got {t}")
    return t


def _lengths(lengths: object) -> np.ndarray:
    return real_array(lengths, "lengths", "(4,) or (N, 4)", "m", KinematicsError)


def forward_kinematics(
    robot: ShoulderModel, lengths: object, tol: float = 1e-6
) -> ForwardKinematicsResult | BatchForwardKinematicsResult:
    """All real branches of the closed-form forward kinematics for one set of four lengths.

    Args:
        robot: :class:`~shoulder_opt.kinematics.robot.HydraulicShoulder`.
        lengths: Shape (4,) [m], finite and positive; shape (N, 4) gives
            :func:`forward_kinematics_batch` (``on_failure="raise"``).
        tol: a candidate is valid when its residual ``max_i |l_i(candidate) - l_i|`` is at most
            this [m]. Raise it for noisy data, or use the least-squares estimate.
    Raises:
        KinematicsError: non-finite or non-positive lengths, or no real branch within ``tol``.
    """
    tol = check_tol(tol)
    l = _lengths(lengths)
    if l.shape != (4,):
        if l.ndim == 2 and l.shape[1] == 4:
            return forward_kinematics_batch(robot, l, tol=tol)
        raise KinematicsError(f"lengths must have shape (4,) or (N, 4) [m], got shape {l.shape}")
    out = np.empty(21)
    k, limit = model_constants(robot)
    code = forward_kinematics_into(l, k, tol, limit, out)
    if code != FK_OK:
        raise _failure(robot, l, tol, code)
    out.flags.writeable = False
    return ForwardKinematicsResult(out, int(out[0]))


def _failure(robot: ShoulderModel, l: np.ndarray, tol: float, code: int) -> KinematicsError:
    """The error for a failure code of :func:`forward_kinematics_into`."""
    ls = l.tolist()
    if code == FK_BAD_INPUT:
        if not np.all(np.isfinite(l)):
            return KinematicsError(f"lengths must be finite [m], got {ls}")
        return KinematicsError(f"lengths must be positive [m], got {ls}")
    c2, s2s3, c1s2, _ = combinations(ls[0], ls[1], ls[2], ls[3], robot.closed_form_constants)
    if code == FK_SINGULAR:
        return KinematicsError(
            f"lengths {ls} m have no real forward kinematics: cos(theta_2) = {c2:.6g} must lie inside (-1, 1) (eq. 20)"
        )
    s2 = math.sqrt(1.0 - min(c2 * c2, 1.0))
    bad = [
        f"{name} = {v:.6g}"
        for name, v in (("cos(theta_2)", c2), ("sin(theta_3)", s2s3 / s2), ("cos(theta_1)", c1s2 / s2))
        if abs(v) > 1.0
    ]
    if bad:
        return KinematicsError(
            f"lengths {ls} m have no real forward kinematics: {', '.join(bad)} must lie in [-1, 1] "
            f"(eqs. 20-25), and clipped they miss the lengths by more than tol = {tol:g} m"
        )
    return KinematicsError(
        f"lengths {ls} m have no branch consistent with all four legs within tol = {tol:g} m "
        "(inconsistent or noisy lengths: raise tol or use forward_kinematics_lsq)"
    )


def forward_kinematics_batch(
    robot: ShoulderModel, lengths: object, tol: float = 1e-6, on_failure: str = "raise"
) -> BatchForwardKinematicsResult:
    """Closed-form forward kinematics over N sets of lengths (same branches and choice as
    :func:`forward_kinematics`).

    Args:
        robot: :class:`~shoulder_opt.kinematics.robot.HydraulicShoulder`.
        lengths: Shape (N, 4) or (4,) [m].
        tol: residual bound for a valid branch [m].
        on_failure: ``"raise"`` raises :class:`KinematicsError` naming the first failing samples;
            ``"mask"`` returns NaN angles with ``valid = False`` there.
    """
    tol = check_tol(tol)
    k, limit = model_constants(robot)
    if on_failure not in ("raise", "mask"):
        raise InputError(f"on_failure must be 'raise' or 'mask', got {on_failure!r}")
    l, _ = as_vector_or_batch(lengths, 4, "lengths", "m", error=KinematicsError)
    l = np.ascontiguousarray(l)
    n = len(l)
    angles, residual = np.empty((n, 3)), np.empty(n)
    valid, inside = np.empty(n, dtype=np.bool_), np.empty(n, dtype=np.bool_)
    cand, res = np.empty((n, 4, 3)), np.empty((n, 4))
    forward_kinematics_batch_into(
        l,
        k,
        tol,
        limit,
        angles,
        residual,
        valid,
        inside,
        cand,
        res,
    )
    if on_failure == "raise" and not np.all(valid):
        bad = np.flatnonzero(~valid)
        raise KinematicsError(
            f"{bad.size} of {n} length sets have no real branch within tol = {tol:g} m "
            f"(first at indices {bad[:5].tolist()}, e.g. lengths {l[bad[0]].tolist()} m)"
        )
    return BatchForwardKinematicsResult(
        angles=angles, residual=residual, valid=valid, in_workspace=inside, candidates=cand, candidate_residuals=res
    )
