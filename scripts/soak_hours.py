#!/usr/bin/env python3
"""The in-process soak hours of docs/soak.md: cut a soak plan, then count the hour of a run.

    reach-bench soak --duration 1h --seed S --plan-only --model models/default.safetensors --out P
    python3 scripts/soak_hours.py cut P/scenario.toml 1100 P/hour.toml
    reach-controller simulate --controller rbf --model models/default.safetensors \\
        --scenario P/hour.toml --json --eta 3e-4 > hS.json
    python3 scripts/soak_hours.py count hS.json P/hour.toml [more JSON PLAN pairs ...]

`count` takes the moves that start within the first 3600 s and prints the protective stops
(lost moves), the places (moves ending at rest with a payload) and free reaches (at rest, no
payload) with their worst final error, the moves at rest overshooting by more than 0.5 mm, the
peak joint speed and the largest torque ripple at rest. An analysis aid, not part of the service
or the tests.
"""
import json
import sys
import tomllib

HOUR_S = 3600.0


def cut(src, n, dst):
    parts = open(src).read().split("[[move]]")
    if len(parts) - 1 < n:
        sys.exit(f"{src}: {len(parts) - 1} moves, fewer than {n}")
    open(dst, "w").write("[[move]]".join(parts[: n + 1]))


def count(sim, plan):
    moves = json.load(open(sim))["moves"]
    planned = tomllib.load(open(plan, "rb"))["move"]
    t, rows = 0.0, []
    for m, p in zip(moves, planned):
        if t >= HOUR_S:
            break
        t += m["duration_s"]
        rows.append((m, p))
    rest = [(m, p) for m, p in rows if p["switch_within_m"] == 0.0]
    places = [m["final_error"] for m, p in rest if p["payload_kg"] > 0]
    free = [m["final_error"] for m, p in rest if p["payload_kg"] == 0]
    return (
        f"{sim}: {len(rows)} moves, stops {sum(m['lost'] for m, _ in rows)}; "
        f"places {len(places)} worst {max(places) * 1e3:.3f} mm; "
        f"free reaches {len(free)} worst {max(free) * 1e3:.3f} mm; "
        f"overshoot > 0.5 mm {sum(m['overshoot'] > 5e-4 for m, _ in rest)}; "
        f"peak {max(m['max_joint_speed'] for m, _ in rows):.1f} rad/s; "
        f"ripple max {max(m['rest_ripple'] for m, _ in rows):.2g} Nm"
    )


if __name__ == "__main__":
    a = sys.argv[1:]
    if len(a) == 4 and a[0] == "cut":
        cut(a[1], int(a[2]), a[3])
    elif len(a) >= 3 and a[0] == "count" and len(a) % 2 == 1:
        for sim, plan in zip(a[1::2], a[2::2]):
            try:
                print(count(sim, plan))
            except (OSError, ValueError, KeyError, TypeError) as e:
                sys.exit(f"{sim} / {plan}: not a `simulate --json` file and its plan ({e})")
    else:
        sys.exit("usage: soak_hours.py cut PLAN.toml N OUT.toml | count SIM.json PLAN.toml [...]")
