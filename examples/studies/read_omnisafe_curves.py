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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="the folder holding the task's PNG figures")
    parser.add_argument("--task", choices=sorted(FIGURES), default="halfcheetah",
                        help="whose figures: halfcheetah (default; first_order, second_order, pid) or walker2d "
                             "(first_order, second_order)")
    parser.add_argument("--epochs", type=int, default=10,
                        help=f"average each curve over its last EPOCHS epochs of {EPOCH} steps (default 10)")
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
