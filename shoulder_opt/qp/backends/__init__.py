"""Solver backends of :mod:`shoulder_opt.qp`, one module per solver family.

Each module exposes ``BACKENDS``: a dict mapping a backend name to a
:class:`~shoulder_opt.qp.backends.base.Backend`. :mod:`shoulder_opt.qp.registry` imports the
modules guardedly, so a missing solver package just leaves its names out.
"""
