"""Where each design point of a sweep lives: its group, its part and its row (docs/model.md section 7.1),
computed from the axes on demand, so that no array over the whole grid is ever built.

Points are numbered in table order, the first axis slowest (point p has the axis indices
`np.unravel_index(p, shape)`). The static choice axes (`driveline.axle_diff`, ...: one compiled program
each) split the grid into groups, one per combination of their values, first static axis slowest;
group g holds its points in table order, numbered k = 0 .. m - 1. A group is cut into parts of
`chunk` rows (one device's shard of one compiled call; a group's last part shorter, padded when it is
evaluated): part j of group g holds k in [j chunk, (j + 1) chunk), and parts are numbered group by
group. A part's number and rows follow from the grid and the chunk alone, never from the devices or
processes, so the parts a killed run wrote serve a resumed run launched on other processes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Layout:
    """shape: values per axis; static: the positions of the static choice axes; chunk: rows per part."""

    shape: tuple[int, ...]
    static: tuple[int, ...]
    chunk: int

    @property
    def n(self) -> int:
        return math.prod(self.shape)

    @property
    def rest(self) -> tuple[int, ...]:
        return tuple(i for i in range(len(self.shape)) if i not in self.static)

    @property
    def groups(self) -> int:
        return math.prod(self.shape[i] for i in self.static)

    @property
    def per_group(self) -> int:
        """m, the points of one group."""
        return math.prod(self.shape[i] for i in self.rest)

    @property
    def parts_per_group(self) -> int:
        return -(-self.per_group // self.chunk)

    @property
    def parts(self) -> int:
        return self.groups * self.parts_per_group

    def group_parts(self, g: int) -> range:
        return range(g * self.parts_per_group, (g + 1) * self.parts_per_group)

    def static_indices(self, g: int) -> tuple[int, ...]:
        """The value index on each static axis of group g."""
        return tuple(int(i) for i in np.unravel_index(g, tuple(self.shape[i] for i in self.static))) \
            if self.static else ()

    def part_points(self, part: int) -> np.ndarray:
        """The point numbers [rows] of a part, in row order."""
        g, j = divmod(part, self.parts_per_group)
        k = np.arange(j * self.chunk, min((j + 1) * self.chunk, self.per_group))
        digits = [None] * len(self.shape)
        for pos, i in zip(self.static, self.static_indices(g)):
            digits[pos] = np.full(k.size, i)
        rest = np.unravel_index(k, tuple(self.shape[i] for i in self.rest)) if self.rest else ()
        for pos, d in zip(self.rest, rest):
            digits[pos] = d
        return np.ravel_multi_index(digits, self.shape) if self.shape else np.zeros(1, int)

    def locate(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(part, row in the part) of each point number."""
        if not self.shape:
            return np.zeros_like(points), np.zeros_like(points)
        digits = np.unravel_index(points, self.shape)
        g = np.ravel_multi_index([digits[i] for i in self.static], tuple(self.shape[i] for i in self.static)) \
            if self.static else np.zeros_like(points)
        k = np.ravel_multi_index([digits[i] for i in self.rest], tuple(self.shape[i] for i in self.rest)) \
            if self.rest else np.zeros_like(points)
        return g * self.parts_per_group + k // self.chunk, k % self.chunk


def grid_columns(axes, points: np.ndarray) -> dict[str, np.ndarray]:
    """The grid values {axis name: values [rows]} of the given point numbers (floats, or objects for a
    choice axis)."""
    digits = np.unravel_index(points, tuple(len(a.values) for a in axes)) if axes else ()
    return {a.name: np.array(a.values, dtype=float if a.numeric else object)[d] for a, d in zip(axes, digits)}
