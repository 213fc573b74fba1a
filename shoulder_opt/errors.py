"""Exception hierarchy of :mod:`shoulder_opt`.

Every error the package raises derives from :class:`ShoulderOptError`. Errors caused by bad
input also derive from :class:`ValueError`, so ``except ValueError`` keeps working for callers
that do not know this package.
"""

from __future__ import annotations


class ShoulderOptError(Exception):
    """Root of every exception raised by :mod:`shoulder_opt`."""


class InputError(ShoulderOptError, ValueError):
    """An argument has the wrong shape, type, value or units."""


class GeometryError(InputError):
    """A geometry or actuator parameter is invalid (non-positive length, bad angle, ...)."""


class KinematicsError(ShoulderOptError, ValueError):
    """Kinematics has no valid answer for the input (unreachable lengths, non-finite values)."""


class QPError(ShoulderOptError):
    """Base class of errors raised by the QP layer :mod:`shoulder_opt.qp`."""


class ProblemError(QPError, ValueError):
    """A quadratic program is malformed (shapes, symmetry, bounds, non-finite values)."""


class SolverNotFound(QPError, ValueError):
    """The requested QP solver is unknown or not installed."""


class SolverError(QPError):
    """A QP solver handle was used wrongly (e.g. a changed sparsity pattern in ``update``)."""


class AllocationError(ShoulderOptError, ValueError):
    """A force-allocation request is malformed (bad torque, bounds, objective)."""


class ControlError(ShoulderOptError, ValueError):
    """An MPC or trajectory request is malformed."""


class PhysicsUnavailableError(ShoulderOptError, ImportError):
    """An optional package of the physical plant (``mujoco``) is missing: ``pip install "shoulder_opt[physics]"``."""
