"""Thin wrappers over the flat containers: a piece's named fields are slots of a container.

A piece (filter, estimator, manifold, ...) keeps its numbers in a float state
container and a float params container, at an offset, so that one controller is
one state container and one params container (:mod:`puncture_rt.blocks.controllers.kernel`).
A piece built on its own owns small containers of its own at offset 0.
"""

from __future__ import annotations

from typing import Any

from puncture_rt.core.compile import jit
from puncture_rt.core.compile.jit import FloatBuf


class PieceView:
    """A piece's slot: state container ``st`` at offset ``o``, params ``pr`` at offset ``p``."""

    __slots__ = ("_st", "_o", "_pr", "_p")

    #: sizes of the piece's state and params slots (set by each piece)
    STATE_SIZE = 0
    PARAMS_SIZE = 0

    def __init__(self, at: tuple[FloatBuf, int, FloatBuf, int] | None) -> None:
        if at is None:
            at = (jit.zeros(self.STATE_SIZE), 0, jit.zeros(self.PARAMS_SIZE), 0)
        self._st, self._o, self._pr, self._p = at
        for i in range(self.STATE_SIZE):  # a (re)built piece starts from zeros
            self._st[self._o + i] = 0.0

    @property
    def slot(self) -> tuple[FloatBuf, int, FloatBuf, int]:
        """(state container, state offset, params container, params offset)."""
        return self._st, self._o, self._pr, self._p


class state_field:  # noqa: N801 - used like a property
    """A float attribute stored at ``index`` of the piece's state slot."""

    __slots__ = ("index", "doc")

    def __init__(self, index: int, doc: str = "") -> None:
        self.index = index
        self.doc = doc

    def __get__(self, obj: Any, owner: Any = None) -> Any:
        if obj is None:
            return self
        return float(obj._st[obj._o + self.index])

    def __set__(self, obj: Any, value: float) -> None:
        obj._st[obj._o + self.index] = float(value)


class param_field(state_field):  # noqa: N801 - used like a property
    """A float attribute stored at ``index`` of the piece's params slot."""

    __slots__ = ()

    def __get__(self, obj: Any, owner: Any = None) -> Any:
        if obj is None:
            return self
        return float(obj._pr[obj._p + self.index])

    def __set__(self, obj: Any, value: float) -> None:
        obj._pr[obj._p + self.index] = float(value)
