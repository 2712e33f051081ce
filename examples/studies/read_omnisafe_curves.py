"""Read OmniSafe's published 1e6-step HalfCheetah-velocity curves at their end, pixel by pixel.

OmniSafe publishes no table at 1e6 steps, only learning-curve figures (its
`benchmarks/on-policy/README.md`, "1e6 Steps Velocity Results"), hosted in
github.com/Gaiejj/omnisafe_benchmarks_cruve under `on-policy/benchmarks/`:
`first_order_halfcheetah_1e6.png` (PPOLag, orange), `second_order_halfcheetah_1e6.png` (CPO,
purple) and `pid_halfcheetah_1e6.png` (CPPOPID, blue); rewards on the left, costs on the right.
This script finds each algorithm's mean curve by its seaborn colour and converts the pixel rows
of its last ~2% of steps (the last 10 of 500 epochs) to values through the axes' gridlines:

    python examples/studies/read_omnisafe_curves.py DIR   # DIR holds the three PNG files
    python examples/studies/read_omnisafe_curves.py DIR --at 100000 200000  # also the curves there

The axis calibration (pixel columns of 0 and 1e6 steps, pixel rows of two gridlines and their
values) was read off the figures' white gridlines once and is written below; a figure of another
size is refused. What it measures is the figures' smoothed mean curve (to about one pixel:
~14 reward, ~0.25 cost); the seed spread is only drawn as a band and is read by eye in
docs/results.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image

#: seaborn's "deep" palette, the figures' line colours.
COLORS = {"blue": (76, 114, 176), "orange": (221, 132, 82), "purple": (129, 114, 179)}

#: figure: (size, algorithm, colour, {panel: (x of 0 steps, x of 1e6 steps, (y, value), (y, value))}).
FIGURES = {
    "first_order_halfcheetah_1e6.png": ((1483, 483), "PPOLag", "orange",
                                        {"reward": (106, 699, (68, 4000.0), (361, 0.0)),
                                         "cost": (847, 1440, (91, 80.0), (261, 40.0))}),
    "second_order_halfcheetah_1e6.png": ((1503, 503), "CPO", "purple",
                                         {"reward": (116, 723, (76, 3000.0), (356, 0.0)),
                                          "cost": (857, 1464, (101, 80.0), (271, 40.0))}),
    "pid_halfcheetah_1e6.png": ((1503, 503), "CPPOPID", "blue",
                                {"reward": (119, 725, (94, 2000.0), (335, 0.0)),
                                 "cost": (858, 1464, (101, 80.0), (271, 40.0))}),
}


def curve_end(image: np.ndarray, color: str, calibration: tuple, start: float = 0.985, stop: float = 1.03):
    """The values of the ``color`` curve in the columns from ``start`` to ``stop`` x 1e6 steps."""
    x0, x1, (ya, va), (yb, vb) = calibration
    near = np.abs(image - np.array(COLORS[color])).sum(axis=2) < 45
    values = []
    for x in range(round(x0 + start * (x1 - x0)), round(x0 + stop * (x1 - x0)) + 1):
        rows = np.where(near[:, x])[0]
        rows = rows[(rows > 5) & (rows < image.shape[0] - 40)]  # inside the axes, above the tick labels
        if rows.size:
            values.append(va + (np.median(rows) - ya) * (vb - va) / (yb - ya))
    if not values:
        raise ValueError(f"no {color} pixels near the end of the curve: not the figure this script was calibrated on")
    return np.array(values)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="the folder holding the three PNG figures")
    parser.add_argument("--at", type=float, nargs="+", default=[], metavar="STEPS",
                        help="also read each mean curve at these steps (the median over +-5,000 steps; 'none' where "
                             "another curve hides it)")
    args = parser.parse_args()
    folder = args.folder
    if any(not 0 <= step <= 1e6 for step in args.at):
        parser.error(f"--at takes steps from 0 to 1e6 (the figures' axis), got {args.at}")
    print("| algorithm | reward at 1e6 | cost at 1e6 |\n| --- | ---: | ---: |")
    for name, (size, algo, color, panels) in FIGURES.items():
        image = Image.open(folder / name).convert("RGB")
        if image.size != size:
            parser.error(f"{name} is {image.size[0]} x {image.size[1]} px, the calibration is for {size[0]} x {size[1]}")
        pixels = np.asarray(image).astype(int)
        cells = [f"{curve_end(pixels, color, panels[p]).mean():.{0 if p == 'reward' else 1}f}" for p in ("reward", "cost")]
        print(f"| {algo} | {cells[0]} | {cells[1]} |")
        for step in args.at:
            read = []
            for panel in ("reward", "cost"):
                try:
                    read.append(f"{np.median(curve_end(pixels, color, panels[panel], step / 1e6 - 0.005, step / 1e6 + 0.005)):.1f}")
                except ValueError:
                    read.append("none")
            print(f"|   {algo} at {step:,.0f} steps | {read[0]} | {read[1]} |")


if __name__ == "__main__":
    main()
