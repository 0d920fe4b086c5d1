"""Readers for the MovingAI grid benchmark (https://movingai.com/benchmarks/formats.html).

Maps: header ``type octile / height H / width W / map`` then H rows of W characters; ``.`` and ``G``
are passable, everything else is blocked. Scenarios: first line ``version 1``, then tab-separated
``bucket map width height start_x start_y goal_x goal_y optimal_length``; (0, 0) is the upper-left
cell and x is the column, so a point (x, y) is cell (row=y, col=x).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PASSABLE = ".G"


@dataclass(frozen=True)
class Scenario:
    """One benchmark query; ``start``/``goal`` are (x, y) = (col, row); ``optimal`` in cells (octile)."""

    bucket: int
    map: str
    width: int
    height: int
    start: tuple[int, int]
    goal: tuple[int, int]
    optimal: float

    @property
    def start_cell(self) -> tuple[int, int]:
        """(row, col) of the start."""
        return (self.start[1], self.start[0])

    @property
    def goal_cell(self) -> tuple[int, int]:
        """(row, col) of the goal."""
        return (self.goal[1], self.goal[0])


def read_map(path: str | os.PathLike) -> np.ndarray:
    """Read a ``.map`` file; returns the bool (H, W) passability mask, row 0 at the top."""
    lines = Path(path).read_text().splitlines()
    header: dict[str, str] = {}
    i = 0
    while i < len(lines) and lines[i].strip().lower() != "map":
        parts = lines[i].split()
        if parts:
            header[parts[0].lower()] = parts[1] if len(parts) > 1 else ""
        i += 1
    if i == len(lines) or "height" not in header or "width" not in header:
        raise ValueError(f"{path}: missing 'height', 'width' or 'map' header line")
    H, W = int(header["height"]), int(header["width"])
    rows = lines[i + 1 : i + 1 + H]
    if len(rows) != H or any(len(r) < W for r in rows):
        raise ValueError(f"{path}: expected {H} rows of {W} characters")
    chars = np.array([list(r[:W]) for r in rows])
    return np.isin(chars, list(PASSABLE))


def read_scenarios(path: str | os.PathLike) -> list[Scenario]:
    """Read a ``.scen`` file into a list of :class:`Scenario` (file order)."""
    lines = Path(path).read_text().splitlines()
    if not lines or not lines[0].lower().startswith("version"):
        raise ValueError(f"{path}: first line must be 'version 1'")
    out = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        f = line.split("\t")
        if len(f) != 9:
            raise ValueError(f"{path}:{n}: expected 9 tab-separated fields, got {len(f)}")
        b, w, h, sx, sy, gx, gy = (int(v) for v in (f[0], *f[2:8]))
        out.append(Scenario(b, f[1], w, h, (sx, sy), (gx, gy), float(f[8])))
    return out
