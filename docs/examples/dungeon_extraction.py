"""The dungeon task's extraction on one train map: the grid A* reference path (L_ref), the 60 px sensing windows
every 10 cells along it, and the circles the window sensor fitted (docs/dungeon.md, docs/dungeon_extraction.png).

    python docs/examples/dungeon_extraction.py [MAP.png] [OUT.png]
"""

import sys
from pathlib import Path

import numpy as np

from ocp_snam.nav.sensing import PixelSensor
from ocp_snam.plotting.dungeon import plot_dungeon_paths
from ocp_snam.settings import Settings
from ocp_snam.worlds.dungeon import load_dungeon, reference_path

ROOT = Path(__file__).resolve().parents[2]


def main(argv: list[str]) -> int:
    src = Path(argv[0]) if argv else ROOT.parent / "shared" / "data" / "dungeon_maps" / "train" / "3.png"
    out = Path(argv[1]) if len(argv) > 1 else ROOT / "docs" / "dungeon_extraction.png"
    s = Settings().dungeon
    m = load_dungeon(src)
    path = reference_path(m, s.radius)
    xy = path.cells[:, ::-1] + 0.5                    # (row, col) cells to (x, y) pixel centres
    at = xy[::10]
    sensor = PixelSensor(m.free, s.window_half, s.circle_slack)
    circles = np.vstack([sensor.sense(c) for c in at])
    plot_dungeon_paths(m, {"grid A*": xy}, out, s.window_half, circles={"grid A*": circles},
                       sensed_at={"grid A*": at},
                       title=f"{src.name}: L_ref = {path.length:.1f} px, {len(circles)} circles "
                             f"(slack {s.circle_slack} px) from {len(at)} windows")
    print(f"wrote {out}: L_ref {path.length:.1f} px, {len(circles)} circles from {len(at)} windows")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
