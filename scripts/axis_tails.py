#!/usr/bin/env python3
"""Where the frozen network misses issue #3's per-move goals: by the straight line's nearest
approach to the yaw axis (world z).

For the moves of one or more `reach-controller validate --json` files this prints, per band of
that distance (the horizontal distance from the axis of the segment's point nearest to it, as
`validate::line_rho` computes it), how many moves there are, how many miss at least one goal
(`screen_tails.meets_every_goal`), and how many of those are lost or stray more than 10 mm.

    python3 scripts/axis_tails.py screen-777.json [screen-778.json ...]

An analysis aid (docs/learning.md), not part of the service or the tests. Needs numpy.
"""
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from screen_tails import meets_every_goal  # noqa: E402

BANDS = [0.0, 0.05, 0.1, 0.15, 0.2, 0.3, 0.5, np.inf]


def line_rho(a, b):
    a, d = np.asarray(a[:2]), np.asarray(b[:2]) - np.asarray(a[:2])
    len2 = d @ d
    t = 0.0 if len2 == 0 else float(np.clip(-(a @ d) / len2, 0.0, 1.0))
    return float(np.hypot(*(a + t * d)))


def main(paths):
    rows = []
    for p in paths:
        with open(p) as f:
            for m in json.load(f)["moves"]:
                n = m["net"]
                rho = line_rho(n["start"], n["target"])
                rows.append((rho, not meets_every_goal(m), n["lost"] or n["path_deviation"] > 0.01))
    r = np.array(rows, dtype=float)
    print(f"{len(r)} moves, {int(r[:, 1].sum())} miss a goal")
    for lo, hi in zip(BANDS, BANDS[1:]):
        k = (r[:, 0] >= lo) & (r[:, 0] < hi)
        if k.any():
            print(
                f"line within {lo:.2f}-{hi:.2f} m of the yaw axis: {k.sum()} moves, "
                f"miss a goal {int(r[k, 1].sum())} ({100 * r[k, 1].mean():.1f} %), "
                f"lost or path > 10 mm {int(r[k, 2].sum())}"
            )


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: axis_tails.py VALIDATE.json [...]")
    try:
        main(sys.argv[1:])
    except (OSError, ValueError, KeyError, TypeError) as e:
        sys.exit(f"not a `reach-controller validate --json` file ({e})")
