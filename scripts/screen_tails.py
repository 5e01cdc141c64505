#!/usr/bin/env python3
"""The tails of a validation screen: what docs/learning.md's screen tables count.

For each file written by `reach-controller validate --json` this prints, for the frozen network:
moves lost; the final error's median (over every move, as `validate` reports it) and how many
moves that are not lost end above 1 mm and at or above 2.5 mm (and the worst of them); the path
deviation's median, 99th percentile (the 'higher' rank: the 991st of 1000 sorted) and worst, and
how many stray more than 10 mm from the straight line; how many miss the teacher's rise time on
the same move by more than 5 % either way; how many overshoot by more than 0.5 mm; and how many
meet every one of issue #3's per-move goals at once (not lost, final below 1 mm, rise within 5 %
of the teacher's, overshoot below 0.5 mm, path within 10 mm of the line).

    reach-controller validate --model M --moves 1000 --seed 777 --json > screen.json
    python3 scripts/screen_tails.py screen.json [more.json ...]

An analysis aid (docs/learning.md), not part of the service or the tests. Needs numpy.
"""
import json
import sys

import numpy as np


def meets_every_goal(m):
    """One move of a `validate --json` file meets every per-move goal of issue #3."""
    n = m["net"]
    return (
        not n["lost"]
        and n["final_error"] < 1e-3
        and m["rise_rel"] is not None
        and abs(m["rise_rel"]) <= 0.05
        and n["overshoot"] < 5e-4
        and n["path_deviation"] <= 1e-2
    )


def tails(path):
    with open(path) as f:
        d = json.load(f)
    moves = d["moves"]
    ok = [m for m in moves if not m["net"]["lost"]]
    end = np.array([m["net"]["final_error"] for m in ok]) * 1e3
    path_mm = np.array([m["net"]["path_deviation"] for m in ok]) * 1e3
    rise = np.array([np.inf if m["rise_rel"] is None else abs(m["rise_rel"]) for m in ok])
    over = np.array([m["net"]["overshoot"] for m in ok]) * 1e3
    every = sum(1 for m in moves if meets_every_goal(m))
    s = d["summary"]
    return (
        f"{path}: {len(moves)} moves, lost {len(moves) - len(ok)}; "
        f"final median {s['median_final_mm']:.3f} mm, above 1 mm {(end > 1).sum()}, "
        f"at or above 2.5 mm {(end >= 2.5).sum()}, worst not lost {end.max():.2f} mm; "
        f"path median {np.median(path_mm):.1f} / p99 "
        f"{np.percentile(path_mm, 99, method='higher'):.0f} / worst {path_mm.max():.0f} mm, "
        f"above 10 mm {(path_mm > 10).sum()}; rise more than 5 % off {(rise > 0.05).sum()}; "
        f"overshoot above 0.5 mm {(over > 0.5).sum()}; every goal met {every} of {len(moves)}"
    )


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: screen_tails.py VALIDATE.json [...]")
    for p in sys.argv[1:]:
        try:
            print(tails(p))
        except (OSError, ValueError, KeyError, TypeError) as e:
            sys.exit(f"{p}: not a `reach-controller validate --json` file ({e})")
