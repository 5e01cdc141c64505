#!/usr/bin/env python3
"""A model's static end error, predicted from its own fit at rest on the target.

At rest on the target the frozen network settles where its torque equals the teacher's, so a
torque error r at a rest state moves the tip by about e* = -(df/de)^-1 r, with df/de the network's
own stiffness (finite differences in the tip error input, +-0.5 mm). For rows at rest on the
target of a data file from `reach-controller generate` (|e| < 2 mm, |qd| < 0.02 rad/s) this prints
the torque error per joint, the predicted end error, and the share of it that each joint's error
alone would cause; and the error binned by shoulder pitch q2 (where the rare poses are).

    pip install numpy safetensors
    reach-controller generate --samples 200000 --seed 99 --stride 25 --fresh-start 1 --out fs.bin
    python3 scripts/static_end_error.py models/default.safetensors fs.bin

An analysis aid (docs/learning.md), not part of the service or the tests.
"""
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from rbf_model import Model  # noqa: E402


def main(model_path, data_path, rows=3000, seed=0):
    f = Model(model_path)
    raw = open(data_path, "rb").read()
    if raw[:8] != b"REACHDAT":
        sys.exit(f"{data_path}: not a binary data file of reach-controller generate (.bin)")
    n = int.from_bytes(raw[16:24], "little")
    d = np.frombuffer(raw[24:], dtype="<f8").reshape(n, 13)
    x, y = d[:, :10], d[:, 10:]
    rest = (np.linalg.norm(x[:, 6:9], axis=1) < 0.002) & (np.linalg.norm(x[:, 3:6], axis=1) < 0.02)
    x, y = x[rest], y[rest]
    err = f(x) - y
    print(f"{model_path}: {len(x)} rows at rest on the target in {data_path}")
    print("torque error |f - tau| per joint, Nm (median / 90 % / 99 % / max; RMS):")
    for j in range(3):
        a = np.abs(err[:, j])
        q = np.quantile(a, [0.5, 0.9, 0.99, 1])
        print(f"  joint {j + 1}: " + " / ".join(f"{v:.4f}" for v in q) + f"; RMS {np.sqrt((a**2).mean()):.4f}")
    print("by shoulder pitch q2 (rad): rows, RMS error per joint (Nm)")
    q2 = x[:, 1]
    for lo, hi in [(-3.2, -0.5), (-0.5, 0.5), (0.5, 1.5), (1.5, 2.5), (2.5, 3.2)]:
        k = (q2 >= lo) & (q2 < hi)
        if k.any():
            rms = np.sqrt((err[k] ** 2).mean(0))
            print(f"  [{lo:+.1f}, {hi:+.1f}) {k.sum():6d}  " + " / ".join(f"{v:.3f}" for v in rms))
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(x), min(rows, len(x)), replace=False)
    xs, r = x[idx], err[idx]
    h = 5e-4
    jf = np.zeros((len(xs), 3, 3))
    for k in range(3):
        xp, xm = xs.copy(), xs.copy()
        xp[:, 6 + k] += h
        xm[:, 6 + k] -= h
        jf[:, :, k] = (f(xp) - f(xm)) / (2 * h)
    de = np.linalg.norm(np.linalg.solve(jf, r[:, :, None])[:, :, 0], axis=1) * 1e3
    q = np.quantile(de, [0.5, 0.75, 0.9, 0.99, 1])
    print(f"predicted end error on {len(xs)} of them, mm (median / 75 / 90 / 99 % / max): "
          + " / ".join(f"{v:.3f}" for v in q)
          + f"; below 0.5 mm {100 * (de < 0.5).mean():.0f} %, below 1 mm {100 * (de < 1).mean():.0f} %")
    for j in range(3):
        rj = np.zeros_like(r)
        rj[:, j] = r[:, j]
        dj = np.linalg.norm(np.linalg.solve(jf, rj[:, :, None])[:, :, 0], axis=1) * 1e3
        print(f"  joint {j + 1}'s error alone: median {np.median(dj):.3f} mm, 90 % {np.quantile(dj, 0.9):.3f} mm")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
