"""Named blocks of a flat list of floats: the one place that counts positions.

The physics cores publish their smooth outputs as one flat list of plain floats (numpy's
per-call cost on 3-vectors exceeds the arithmetic), and the FMUs keep their Real outputs the
same way. ``Blocks`` names the parts of such a list once, in order, and everything else asks
it for slices instead of counting indices; ``Assembly`` builds a model's output list from the
core's list and the values the model adds, block by block.
"""
from __future__ import annotations

from typing import Iterable, Mapping, Sequence


class Blocks:
    """Blocks ``(name, size)`` laid out one after another: ``self[name]`` is the block's slice."""

    def __init__(self, pairs: Iterable[tuple[str, int]]):
        self.slices: dict[str, slice] = {}
        i = 0
        for name, n in pairs:
            if name in self.slices:
                raise ValueError(f"block {name!r} appears twice")
            self.slices[name] = slice(i, i + n)
            i += n
        self.size = i

    def __getitem__(self, name: str) -> slice:
        return self.slices[name]

    def __contains__(self, name: str) -> bool:
        return name in self.slices

    def __iter__(self):
        """(name, size) of every block, in order: the pairs it was made from."""
        return iter([(name, sl.stop - sl.start) for name, sl in self.slices.items()])

    def names(self) -> list[str]:
        return list(self.slices)

    def length(self, name: str) -> int:
        sl = self.slices[name]
        return sl.stop - sl.start

    def fill(self, values: Mapping[str, float]) -> list:
        """A flat list with every element of block ``name`` equal to ``values[name]``."""
        out: list = []
        for name in self.slices:
            out += [values[name]] * self.length(name)
        return out

    def assembly(self, source: "Blocks", added: Sequence[str]) -> "Assembly":
        """How to build this layout from ``source``'s list and the blocks named in ``added``
        (given separately, in that order, to :meth:`Assembly.build`)."""
        return Assembly(self, source, added)


class Assembly:
    """A flat list in ``target`` order from a ``source`` list plus ``added`` blocks.

    Neighbouring blocks that are neighbours in the source too are copied as one slice, so
    building costs a few list operations, as hand-written slicing would."""

    def __init__(self, target: Blocks, source: Blocks, added: Sequence[str]):
        added = list(added)
        steps: list = []            # (True, slice of source) or (False, index into added)
        for name in target.names():
            if name in source:
                sl = source[name]
                if sl.stop - sl.start != target.length(name):
                    raise ValueError(f"block {name!r}: {sl.stop - sl.start} values in the source, "
                                     f"{target.length(name)} in the target")
                if steps and steps[-1][0] and steps[-1][1].stop == sl.start:
                    steps[-1] = (True, slice(steps[-1][1].start, sl.stop))
                else:
                    steps.append((True, sl))
            elif name in added:
                steps.append((False, added.index(name)))
            else:
                raise ValueError(f"block {name!r} is neither in the source nor added")
        self.steps = tuple(steps)

    def build(self, source: list, added: Sequence[list]) -> list:
        out: list = []
        for from_source, key in self.steps:
            out += source[key] if from_source else added[key]
        return out
