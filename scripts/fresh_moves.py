#!/usr/bin/env python3
"""Sums `reach-controller compare --json` files: the 300 fresh moves of docs/adaptation.md.

    for s in 12 13 14 15 16; do reach-controller compare --moves 20 --seed $s --json > f$s.json; done
    reach-controller compare --moves 200 --seed 100 --json > f100.json
    python3 scripts/fresh_moves.py f*.json

For each learned controller and payload: moves, ok (below 1 mm with the rise within 10 % of the
teacher's, `compare`'s last column), lost, and the worst final error, rise, path and overshoot
over all files. An analysis aid, not part of the service or the tests.
"""
import json
import sys

if len(sys.argv) < 2:
    sys.exit("usage: fresh_moves.py COMPARE.json [...]")
acc = {}
for f in sys.argv[1:]:
    try:
        rows = json.load(open(f))
    except (OSError, ValueError) as e:
        sys.exit(f"{f}: not a `reach-controller compare --json` file ({e})")
    for r in rows:
        # A controller that never rose to 90 % has a NaN rise, which JSON writes as null.
        r = {k: float("inf") if v is None else v for k, v in r.items()}
        a = acc.setdefault((r["controller"], r["payload_kg"]), [0, 0, 0, 0.0, 0.0, 0.0, 0.0])
        a[0] += r["moves"]
        a[1] += r["within_goal"]
        a[2] += r["lost"]
        for i, k in enumerate(["final_worst_mm", "rise_rel_worst", "path_worst_mm", "overshoot_worst_mm"]):
            a[3 + i] = max(a[3 + i], r[k])
for (c, p), a in acc.items():
    if not c.startswith("teacher"):
        print(
            f"{c:28s} {p:.0f} kg: {a[1]}/{a[0]} ok, lost {a[2]}, final worst {a[3]:.3f} mm, "
            f"rise worst {100 * a[4]:.1f} %, path worst {a[5]:.1f} mm, overshoot worst {a[6]:.2f} mm"
        )
