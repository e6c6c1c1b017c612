"""Abstract state that an update replaces entry by entry and never changes in place."""
from __future__ import annotations


class ReplaceOnlyDict(dict):
    """A dict held as a system's abstract state, whose entries the system's updates replace
    (`ReplaceOnlyDict(s, key=new)`, `s["ms"] + [ms]`) and never change in place.

    Drake copies abstract state with copy.deepcopy before each update event (twice per
    event here). For this dict the copy is a new dict of the same entries, so the
    trajectories it holds (arrays of a few hundred samples) are shared, not copied:
    ~90 µs less per copy of the trajectory stitcher's state, at 200 copies per simulated
    second (docs/performance.md §Plant and the rest). Sharing is safe because nothing in them is
    ever written after they are made; two Contexts therefore never see each other's
    changes."""

    __slots__ = ()

    def __deepcopy__(self, memo):
        return type(self)(self)
