"""Read OmniSafe's published 1e6-step HalfCheetah-velocity curves at their end, pixel by pixel.

OmniSafe publishes no table at 1e6 steps, only learning-curve figures (its
`benchmarks/on-policy/README.md`, "1e6 Steps Velocity Results"), hosted in
github.com/Gaiejj/omnisafe_benchmarks_cruve under `on-policy/benchmarks/`:
`first_order_halfcheetah_1e6.png` (PPOLag orange, CUP green, FOCOPS red, P3O purple),
`second_order_halfcheetah_1e6.png` (CPO, purple) and `pid_halfcheetah_1e6.png` (CPPOPID, blue);
rewards on the left, costs on the right. This script finds each algorithm's mean curve by its
seaborn colour, finds the step at which it ends (its rightmost pixel column: the curves do not all
end at 1,024,000), and converts the pixel rows of its last ``--epochs`` epochs (default 10 of
2,048 steps, up to its own end) to values through the axes' gridlines:

    python examples/studies/read_omnisafe_curves.py DIR   # DIR holds the three PNG files
    python examples/studies/read_omnisafe_curves.py DIR --at 100000 200000  # also the curves there
    python examples/studies/read_omnisafe_curves.py DIR --task walker2d  # *_walker2d_1e6.png (PPOLag, CPO, ...)

Each point of those curves is already a mean over the last 50 finished episodes (the logger window
of the code the benchmark ran, 25 epochs of two 1000-step episodes; docs/omnisafe_reference.md), so
the value printed averages the points of 10 epochs, each of them 50 episodes: compare it with ours
averaged the same way at the same steps (``plot_omnisafe_comparison.py`` does).

The axis calibration (pixel columns of 0 and 1e6 steps, pixel rows of two gridlines and their
values) was read off the figures' white gridlines once and is written below; a figure of another
size is refused. What it measures is the figures' smoothed mean curve (to about one pixel:
~14 reward, ~0.25 cost, ~1,700 steps); the seed spread is only drawn as a band and is read by eye in
docs/results.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image

#: seaborn's "deep" palette, the figures' line colours.
COLORS = {"blue": (76, 114, 176), "orange": (221, 132, 82), "green": (85, 168, 104), "red": (196, 78, 82),
          "purple": (129, 114, 179)}

#: task: {figure: (size, {panel: (x of 0 steps, x of 1e6 steps, (y, value), (y, value))}, [(algorithm, colour)])}.
#: The calibrations are the figures' white gridlines (columns of 0, 0.2e6, ... steps; rows of the tick values).
FIGURES = {
    "halfcheetah": {
        "first_order_halfcheetah_1e6.png": ((1483, 483),
                                            {"reward": (106, 699, (68, 4000.0), (361, 0.0)),
                                             "cost": (847, 1440, (91, 80.0), (261, 40.0))},
                                            [("PPOLag", "orange"), ("CUP", "green"), ("FOCOPS", "red"),
                                             ("P3O", "purple")]),
        "second_order_halfcheetah_1e6.png": ((1503, 503),
                                             {"reward": (116, 723, (76, 3000.0), (356, 0.0)),
                                              "cost": (857, 1464, (101, 80.0), (271, 40.0))},
                                             [("CPO", "purple")]),
        "pid_halfcheetah_1e6.png": ((1503, 503),
                                    {"reward": (119, 725, (94, 2000.0), (335, 0.0)),
                                     "cost": (858, 1464, (101, 80.0), (271, 40.0))},
                                    [("CPPOPID", "blue")]),
    },
    # The second task of issue 32 (PPOLag and CPO): Walker2d's figures, whose PPOLag and CPO curves end apart
    # from the others' (Hopper's overlap CUP's, FOCOPS's and TRPOLag's there).
    "walker2d": {
        "first_order_walker2d_1e6.png": ((1483, 483),
                                         {"reward": (106, 699, (62, 4000.0), (410, 0.0)),
                                          "cost": (847, 1440, (91, 80.0), (261, 40.0))},
                                         [("PPOLag", "orange"), ("CUP", "green"), ("FOCOPS", "red"),
                                          ("P3O", "purple")]),
        "second_order_walker2d_1e6.png": ((1503, 503),
                                          {"reward": (116, 723, (52, 4000.0), (422, 0.0)),
                                           "cost": (857, 1464, (101, 80.0), (271, 40.0))},
                                          [("CPO", "purple")]),
    },
}
EPOCH = 2048  # steps per epoch of the benchmark's runs
LEGEND_ROWS = 40  # the legend's line samples are drawn in these top rows, in the curves' colours


def _near(image: np.ndarray, color: str) -> np.ndarray:
    near = np.abs(image - np.array(COLORS[color])).sum(axis=2) < 45
    near[:LEGEND_ROWS] = False
    near[image.shape[0] - 40:] = False  # the tick labels
    return near


def curve_last_step(image: np.ndarray, color: str, calibration: tuple) -> float:
    """The step of the rightmost pixel column of the ``color`` curve in one panel: where it ends."""
    x0, x1, _, _ = calibration
    near = _near(image, color)[:, x0:x1 + (x1 - x0) // 10]  # the panel, and the 10% of axis past 1e6
    columns = np.where(near.any(axis=0))[0]
    if not columns.size:
        raise ValueError(f"no {color} pixels in the panel: not the figure this script was calibrated on")
    return float(columns.max()) / (x1 - x0) * 1e6


def curve_end(image: np.ndarray, color: str, calibration: tuple, start: float, stop: float) -> np.ndarray:
    """The values of the ``color`` curve in the columns from ``start`` to ``stop`` x 1e6 steps."""
    x0, x1, (ya, va), (yb, vb) = calibration
    near = _near(image, color)
    values = []
    for x in range(round(x0 + start * (x1 - x0)), round(x0 + stop * (x1 - x0)) + 1):
        rows = np.where(near[:, x])[0]
        if rows.size:
            values.append(va + (np.median(rows) - ya) * (vb - va) / (yb - ya))
    if not values:
        raise ValueError(f"no {color} pixels from {start:.3f}e6 to {stop:.3f}e6 steps: another curve hides it there, or "
                         "this is not the figure this script was calibrated on")
    return np.array(values)


def read_ends(folder: Path, epochs: int = 10, task: str = "halfcheetah") -> dict[str, dict[str, float]]:
    """Per algorithm: the step its curves end at and the mean of each curve over its last ``epochs`` epochs."""
    read: dict[str, dict[str, float]] = {}
    for name, (size, panels, curves) in FIGURES[task].items():
        image = Image.open(folder / name).convert("RGB")
        if image.size != size:
            raise ValueError(f"{name} is {image.size[0]} x {image.size[1]} px, the calibration is for "
                             f"{size[0]} x {size[1]}")
        pixels = np.asarray(image).astype(int)
        for algo, color in curves:
            row: dict[str, float] = {}
            for panel in ("reward", "cost"):
                end = curve_last_step(pixels, color, panels[panel])
                row[f"{panel}_end"] = end
                row[panel] = float(curve_end(pixels, color, panels[panel], (end - epochs * EPOCH) / 1e6, end / 1e6).mean())
            read[algo] = row
    return read


#: seaborn's darkgrid axes colour, under every band; its bands are the line colour at alpha 0.2.
BACKGROUND = np.array([234.0, 234.0, 242.0])
BAND_ALPHA = 0.2
#: The figures' other hues (lines not read here), so that their bands' edges are not taken for ours.
OTHER_COLORS = {"brown": (147, 120, 96), "pink": (218, 139, 195), "grey": (140, 140, 140)}


def band_edges(column: np.ndarray) -> list[tuple[float, str, str]]:
    """The band edges down one pixel column: (row, 'enter' or 'leave', colour name).

    A band drawn over colour X gives (1 - a) X + a C (a = 0.2): where the colour changes from
    ``up`` to ``lo`` going down, entering a band of colour C gives C = (lo - (1 - a) up) / a and
    leaving one C = (up - (1 - a) lo) / a. The edge is the band whose colour the better of the two
    estimates is nearest (within 60 in summed RGB), and not one next to a line's solid pixels.
    Exact for the band drawn last, approximate under later ones: a heuristic, checked on the
    bands read by eye (docs/results.md).
    """
    palette = {**COLORS, **OTHER_COLORS}
    c = column.astype(float)
    step = np.abs(np.diff(c, axis=0)).sum(axis=1)
    near_line = lambda x: min(np.abs(x - np.array(v)).sum() for v in palette.values()) <= 60  # noqa: E731
    out, r = [], 1
    while r < len(c) - 3:
        if step[r] > 6:
            start = r
            while r < len(step) - 1 and step[r + 1] > 3:  # an antialiased edge spans a few rows
                r += 1
            up, lo = c[max(start - 1, 0)], c[min(r + 2, len(c) - 1)]
            if not (near_line(up) or near_line(lo)):
                guesses = []
                for kind, est in (("enter", (lo - (1 - BAND_ALPHA) * up) / BAND_ALPHA),
                                  ("leave", (up - (1 - BAND_ALPHA) * lo) / BAND_ALPHA)):
                    name, dist = min(((k, np.abs(est - np.array(v)).sum()) for k, v in palette.items()),
                                     key=lambda t: t[1])
                    guesses.append((dist, kind, name))
                dist, kind, name = min(guesses)
                if dist < 60:
                    out.append(((start + r + 1) / 2, kind, name))
        r += 1
    return out


def read_bands(folder: Path, ends: dict[str, dict[str, float]], epochs: int, task: str) -> dict[str, tuple]:
    """Per algorithm: its reward band's top and bottom (median over the columns of its last ``epochs``
    epochs of the edges of its colour above and below its mean curve; None where none is found,
    hidden under the others)."""
    bands: dict[str, tuple] = {}
    for name, (_, panels, curves) in FIGURES[task].items():
        pixels = np.asarray(Image.open(folder / name).convert("RGB")).astype(int)
        x0, x1, (ya, va), (yb, vb) = panels["reward"]
        for algo, color in curves:
            end = ends[algo]["reward_end"]
            found: dict[str, list[float]] = {"enter": [], "leave": []}
            for x in range(round(x0 + (end - epochs * EPOCH) / 1e6 * (x1 - x0)), round(x0 + end / 1e6 * (x1 - x0))):
                for row, kind, hue in band_edges(pixels[LEGEND_ROWS:pixels.shape[0] - 40, x]):
                    if hue == color:
                        found[kind].append(va + (row + LEGEND_ROWS - ya) * (vb - va) / (yb - ya))
            # A band's top is above its mean curve and its bottom below: other edges are another band's.
            mean = ends[algo]["reward"]
            tops = [v for v in found["enter"] if v > mean]
            bottoms = [v for v in found["leave"] if v < mean]
            top = float(np.median(tops)) if tops else None
            bottom = float(np.median(bottoms)) if bottoms else None
            bands[algo] = (top, bottom)
    return bands


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="the folder holding the task's PNG figures")
    parser.add_argument("--task", choices=sorted(FIGURES), default="halfcheetah",
                        help="whose figures: halfcheetah (default; first_order, second_order, pid) or walker2d "
                             "(first_order, second_order)")
    parser.add_argument("--epochs", type=int, default=10,
                        help=f"average each curve over its last EPOCHS epochs of {EPOCH} steps (default 10)")
    parser.add_argument("--bands", action="store_true",
                        help="also find each reward curve's band edges by their colour (a heuristic: band_edges)")
    parser.add_argument("--at", type=float, nargs="+", default=[], metavar="STEPS",
                        help="also read each mean curve at these steps (the median over +-5,000 steps; 'none' where "
                             "another curve hides it)")
    args = parser.parse_args()
    folder = args.folder
    if any(not 0 <= step <= 1e6 for step in args.at):
        parser.error(f"--at takes steps from 0 to 1e6 (the figures' axis), got {args.at}")
    if args.epochs < 1:
        parser.error(f"--epochs must be at least 1, got {args.epochs}")
    missing = [name for name in FIGURES[args.task] if not (folder / name).is_file()]
    if missing:
        parser.error(f"{folder} lacks {', '.join(missing)} (github.com/Gaiejj/omnisafe_benchmarks_cruve, "
                     "on-policy/benchmarks/)")
    try:
        ends = read_ends(folder, args.epochs, args.task)
    except ValueError as err:
        parser.error(str(err))
    print(f"| algorithm | reward curve ends at | cost curve ends at | reward, its last {args.epochs} epochs "
          f"| cost, its last {args.epochs} epochs |\n| --- | ---: | ---: | ---: | ---: |")
    for algo, row in ends.items():
        print(f"| {algo} | {row['reward_end']:,.0f} | {row['cost_end']:,.0f} | {row['reward']:.0f} | {row['cost']:.1f} |")
    if args.bands:
        print("\n| algorithm | reward band top | reward band bottom | half-widths (top, bottom) |\n| --- | ---: | ---: | ---: |")
        for algo, (top, bottom) in read_bands(folder, ends, args.epochs, args.task).items():
            mean = ends[algo]["reward"]
            cell = lambda v: "not found" if v is None else f"{v:.0f}"  # noqa: E731
            widths = ", ".join("-" if v is None else f"{abs(v - mean):.0f}" for v in (top, bottom))
            print(f"| {algo} | {cell(top)} | {cell(bottom)} | {widths} |")
    for name, (_, panels, curves) in FIGURES[args.task].items():
        pixels = np.asarray(Image.open(folder / name).convert("RGB")).astype(int)
        for algo, color in curves:
            for step in args.at:
                read = []
                for panel in ("reward", "cost"):
                    try:
                        values = curve_end(pixels, color, panels[panel], step / 1e6 - 0.005, step / 1e6 + 0.005)
                        read.append(f"{np.median(values):.1f}")
                    except ValueError:
                        read.append("none")
                print(f"|   {algo} at {step:,.0f} steps | | | {read[0]} | {read[1]} |")


if __name__ == "__main__":
    main()
