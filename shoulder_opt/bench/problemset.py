"""Problem sets for the solver benchmarks, with a documented, versioned on-disk format.

A problem set is a list of :class:`BenchProblem` (a QP plus where it came from), grouped into
*sequences*: problems a controller solves one after the other (one closed-loop MPC run, one
allocation sweep along a trajectory). Sequence order is kept so that warm starts can be measured.

On-disk format, version 1 (``FORMAT_VERSION``): a directory holding

- ``manifest.json``: ``{"format": "shoulder_opt.problemset", "version": 1, "name", "description",
  "generator", "seed", "created", "problems": [{"name", "sequence", "index", "n", "n_eq", "n_in",
  "meta"}, ...]}`` in solve order;
- ``problems.npz``: for problem ``k`` (zero-padded to 6 digits) and each field ``F`` of the QP
  (``P, q, A, b, C, l, u, lb, ub``), either the dense vector ``k/F`` or, for the matrices ``P, A, C``,
  their CSC arrays ``k/F.data``, ``k/F.indices``, ``k/F.indptr``, ``k/F.shape``. Absent fields are
  absent keys. Infinite bounds are stored as ``inf``.

Loading a saved set gives problems equal element by element to the ones saved (same sparsity
patterns, same values, bit for bit).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from shoulder_opt._validation import as_integer
from shoulder_opt.errors import InputError
from shoulder_opt.qp import QuadraticProgram

FORMAT_NAME = "shoulder_opt.problemset"
FORMAT_VERSION = 1
_MATRICES = ("P", "A", "C")
_VECTORS = ("q", "b", "l", "u", "lb", "ub")


@dataclass(frozen=True)
class BenchProblem:
    """One benchmark QP.

    Attributes:
        name: unique name within the set.
        sequence: name of the sequence the problem belongs to (solve order within it = ``index``).
        index: position in its sequence (0-based).
        problem: the QP.
        meta: JSON-serialisable description (pose, horizon, objective, ...).
    """

    name: str
    sequence: str
    index: int
    problem: QuadraticProgram
    meta: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ProblemSet:
    """A named, seeded list of benchmark problems in solve order."""

    name: str
    problems: tuple
    description: str = ""
    generator: str = ""
    seed: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InputError(f"ProblemSet.name must be a non-empty str, got {self.name!r}")
        problems = tuple(self.problems) if isinstance(self.problems, (list, tuple)) else None
        if problems is None or not all(isinstance(p, BenchProblem) for p in problems):
            raise InputError("ProblemSet.problems must be a sequence of BenchProblem values")
        object.__setattr__(self, "problems", problems)

    def sequences(self) -> dict:
        """Sequence name -> list of problems in index order."""
        out: dict = {}
        for p in self.problems:
            out.setdefault(p.sequence, []).append(p)
        for seq in out.values():
            seq.sort(key=lambda p: p.index)
        return out

    def subset(self, per_sequence: int | None = None, sequences: int | None = None) -> ProblemSet:
        """The first ``per_sequence`` problems of the first ``sequences`` sequences (quick runs;
        None: all of them; else integers >= 1)."""
        for name, value in (("per_sequence", per_sequence), ("sequences", sequences)):
            if value is not None:
                as_integer(value, name, 1)
        seqs = list(self.sequences().values())[: sequences or None]
        kept = tuple(p for seq in seqs for p in seq[: per_sequence or None])
        return ProblemSet(self.name, kept, self.description, self.generator, self.seed)


def _qp_fields(problem: QuadraticProgram) -> dict:
    return {f: getattr(problem, f) for f in _MATRICES + _VECTORS}


def save_problem_set(pset: ProblemSet, directory: str | Path) -> Path:
    """Write ``pset`` to ``directory`` (created) in format version 1. Returns the directory."""
    directory = Path(directory)
    for bp in pset.problems:  # before anything is written
        try:
            json.dumps(bp.meta)
        except (TypeError, ValueError) as exc:
            raise InputError(f"problem {bp.name!r}: meta must be JSON-serialisable: {exc}") from None
    directory.mkdir(parents=True, exist_ok=True)
    arrays = {}
    entries = []
    names = set()
    for k, bp in enumerate(pset.problems):
        if bp.name in names:
            raise InputError(f"problem names must be unique, {bp.name!r} repeats")
        names.add(bp.name)
        key = f"{k:06d}"
        for fname, value in _qp_fields(bp.problem).items():
            if value is None:
                continue
            if fname in _MATRICES:
                M = sp.csc_matrix(value) if not sp.issparse(value) else value.tocsc()
                arrays[f"{key}/{fname}.data"] = M.data
                arrays[f"{key}/{fname}.indices"] = M.indices
                arrays[f"{key}/{fname}.indptr"] = M.indptr
                arrays[f"{key}/{fname}.shape"] = np.asarray(M.shape)
                arrays[f"{key}/{fname}.sparse"] = np.asarray(sp.issparse(value))
            else:
                arrays[f"{key}/{fname}"] = np.asarray(value, dtype=float)
        qp = bp.problem
        entries.append(
            dict(
                name=bp.name,
                sequence=bp.sequence,
                index=int(bp.index),
                n=int(qp.n),
                n_eq=int(qp.n_eq),
                n_in=int(qp.n_in),
                meta=bp.meta,
            )
        )
    np.savez_compressed(directory / "problems.npz", **arrays)
    manifest = dict(
        format=FORMAT_NAME,
        version=FORMAT_VERSION,
        name=pset.name,
        description=pset.description,
        generator=pset.generator,
        seed=pset.seed,
        created=time.strftime("%Y-%m-%dT%H:%M:%S"),
        problems=entries,
    )
    (directory / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return directory


def load_problem_set(directory: str | Path) -> ProblemSet:
    """Read a problem set written by :func:`save_problem_set`."""
    directory = Path(directory)
    mpath = directory / "manifest.json"
    if not mpath.is_file():
        raise InputError(f"{directory} is not a problem set: {mpath.name} is missing")
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"{mpath} is not a problem-set manifest (not JSON): {exc}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        manifest = manifest if isinstance(manifest, dict) else {}
        raise InputError(f"{mpath} has format {manifest.get('format')!r}, expected {FORMAT_NAME!r}")
    if manifest.get("version") != FORMAT_VERSION:
        raise InputError(f"{mpath} has format version {manifest.get('version')}, this library reads {FORMAT_VERSION}")
    problems = []
    if not (directory / "problems.npz").is_file():
        raise InputError(f"{directory} is not a complete problem set: problems.npz is missing")
    with np.load(directory / "problems.npz") as data:
        for k, entry in enumerate(manifest["problems"]):
            key = f"{k:06d}"
            kwargs = {}
            for fname in _MATRICES:
                if f"{key}/{fname}.data" in data:
                    M = sp.csc_matrix(
                        (data[f"{key}/{fname}.data"], data[f"{key}/{fname}.indices"], data[f"{key}/{fname}.indptr"]),
                        shape=tuple(int(s) for s in data[f"{key}/{fname}.shape"]),
                    )
                    kwargs[fname] = M if bool(data[f"{key}/{fname}.sparse"]) else M.toarray()
            for fname in _VECTORS:
                if f"{key}/{fname}" in data:
                    kwargs[fname] = data[f"{key}/{fname}"]
            problems.append(
                BenchProblem(
                    entry["name"],
                    entry["sequence"],
                    int(entry["index"]),
                    QuadraticProgram(**kwargs),
                    entry.get("meta", {}),
                )
            )
    return ProblemSet(
        manifest["name"],
        tuple(problems),
        manifest.get("description", ""),
        manifest.get("generator", ""),
        manifest.get("seed"),
    )
