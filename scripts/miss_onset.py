#!/usr/bin/env python3
"""When a frozen network's path misses start: at the move's start, or where it passes the axis.

For the moves of one or more `reach-controller validate --json` files on which the network
strays more than 10 mm from the straight line while the teacher keeps within 5 mm (and the arm
is not lost), this runs the move again in-process (`reach-controller simulate`, the network
from MODEL and the teacher, both logged), and prints per move: the largest distance from the
line and when it comes, when the tip first strays 5 mm, the start's and the path's nearest
distance from the yaw axis, and the network's torque minus the teacher's at the first sample
(both at the same state: the move's start at rest). Then it counts the moves by the time of
the first 5 mm (before 0.1 s: a miss of the start) and by the start's distance from the axis,
over every move of the files.

    python3 scripts/miss_onset.py MODEL screen-777.json [screen-778.json ...]

The `reach-controller` binary is taken from $REACH_CONTROLLER (default
target/release/reach-controller). An analysis aid (docs/learning.md), not part of the
service or the tests. Needs numpy.
"""
import csv
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

R = os.environ.get("REACH_CONTROLLER", "target/release/reach-controller")
START_BANDS = [0.0, 0.15, 0.2, 0.25, 0.3, 0.35, 0.5, np.inf]


def load(path):
    rows = list(csv.DictReader(open(path)))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def line_distance(log):
    """Distance of every logged tip position from the move's straight line, m."""
    s = np.array([log["x"][0], log["y"][0], log["z"][0]])
    g = np.array([log["tx"][0], log["ty"][0], log["tz"][0]])
    u = (g - s) / np.linalg.norm(g - s)
    p = np.stack([log["x"], log["y"], log["z"]], 1) - s
    return np.linalg.norm(p - np.outer(p @ u, u), axis=1)


def meets_every_goal(m):
    n = m["net"]
    return (
        not n["lost"]
        and n["final_error"] < 1e-3
        and abs(m["rise_rel"]) <= 0.05
        and n["overshoot"] < 5e-4
        and n["path_deviation"] <= 0.010
    )


def simulate(controller, model, move, tmp):
    n = move["net"]
    sc = os.path.join(tmp, "move.toml")
    with open(sc, "w") as f:
        f.write(
            f"rate_hz = 1000\nstart = {n['start']}\nadapt = false\n[[move]]\n"
            f"target = {n['target']}\ndamping = {n['damping']}\npayload_kg = 0.0\n"
            "switch_within_m = 0.0\ntimeout_s = 8\n"
        )
    log = os.path.join(tmp, f"{controller}.csv")
    cmd = [R, "simulate", "--controller", controller, "--scenario", sc, "--log", log]
    if controller == "rbf":
        cmd += ["--model", model]
    subprocess.run(cmd, check=True, capture_output=True)
    return load(log)


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    model, files = sys.argv[1], sys.argv[2:]
    early = late = 0
    by_start = np.zeros((len(START_BANDS) - 1, 2), int)
    with tempfile.TemporaryDirectory() as tmp:
        for path in files:
            for m in json.load(open(path))["moves"]:
                n, t = m["net"], m["teacher"]
                rho0 = float(np.hypot(n["start"][0], n["start"][1]))
                b = np.searchsorted(START_BANDS, rho0, side="right") - 1
                by_start[b] += [1, not meets_every_goal(m)]
                if not (n["path_deviation"] > 0.010 and t["path_deviation"] < 0.005):
                    continue
                if n["lost"]:
                    continue
                net, tch = simulate("rbf", model, m, tmp), simulate("teacher", model, m, tmp)
                d = line_distance(net)
                i, k = int(d.argmax()), int(np.argmax(d > 0.005))
                rho_min = float(np.hypot(net["x"], net["y"]).min())
                dtau = [net[f"tau{j}"][0] - tch[f"tau{j}"][0] for j in (1, 2, 3)]
                if net["t"][k] < 0.1:
                    early += 1
                else:
                    late += 1
                print(
                    f"{os.path.basename(path)} move {n['index']:4d}: path {d[i] * 1e3:5.1f} mm at "
                    f"{net['t'][i]:.3f} s, 5 mm at {net['t'][k]:.3f} s; start {rho0:.3f} m, "
                    f"nearest {rho_min:.3f} m from the axis; first torque net - teacher "
                    f"{dtau[0]:+6.1f} {dtau[1]:+6.1f} {dtau[2]:+6.1f} Nm (teacher's tau1 "
                    f"{tch['tau1'][0]:+6.1f})",
                    flush=True,
                )
    print(f"\n{early + late} path misses: {early} stray 5 mm before 0.1 s, {late} later")
    print("by the start's distance from the yaw axis: moves, moves missing a goal")
    for b in range(len(START_BANDS) - 1):
        moves, missed = by_start[b]
        share = 100.0 * missed / max(moves, 1)
        print(f"  {START_BANDS[b]:.2f}-{START_BANDS[b + 1]:.2f} m: {moves:5d} {missed:4d} ({share:.1f} %)")


if __name__ == "__main__":
    main()
