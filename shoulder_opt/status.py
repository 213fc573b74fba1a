"""Base of the per-layer status enums (``EstimateStatus``, ``MPCStatus``, ...)."""

from __future__ import annotations

from collections.abc import Iterable
from enum import Enum
from typing import Any, ClassVar


class StatusEnum(str, Enum):
    """A ``str`` enum whose ``str()`` and hash are its value (``status == "solved"`` works, also in
    sets and dicts of strings) and whose ``.ok`` is True for the values given as ``ok=``::

        class MPCStatus(StatusEnum, ok=("solved", "solved_soft")):
            SOLVED = "solved"
            ...
    """

    _ok_values: ClassVar[frozenset[str]]

    def __init_subclass__(cls, ok: Iterable[str] = (), **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls._ok_values = frozenset(ok)

    __hash__ = str.__hash__

    def __str__(self) -> str:
        return str.__str__(self)

    @property
    def ok(self) -> bool:
        """True when the outcome is usable (the values the subclass names in ``ok=``)."""
        return self in self._ok_values  # a str: its hash and equality are its value's (no .value lookup)
