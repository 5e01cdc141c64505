#!/usr/bin/env python3
"""How far a model's torque is from the arm's yaw symmetry.

The arm's dynamics and the teacher law (SPEC §2) do not depend on the yaw angle q1: gravity is
along the yaw axis, and the spring and damper act alike in every direction. Turning a state
about the axis (q1 + φ, the tip error e turned by φ about z, q̇ and C unchanged) leaves the
teacher's torque as it was. The network sees q1 and e in the world frame (SPEC §3) and has to
learn that from data. This prints, for a sample of the rows of a `reach-controller generate` CSV,
the model's error against the teacher's torque and how much its torque changes when each row is
turned by φ in ±PHI (four angles; a row is kept for an angle only if q1 + φ stays inside the
range of q1 the data hold, 1st to 99th percentile, so that no turned row leaves the workspace's
front half).

    reach-controller generate --samples 200000 --seed 5 --fresh-start 1 --out fresh.csv
    python3 scripts/yaw_symmetry.py models/default.safetensors fresh.csv [PHI]

An analysis aid (docs/learning.md), not part of the service or the tests. Needs numpy and
safetensors.
"""
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from rbf_model import Model  # noqa: E402


def main(model, data, phi_max=0.5, rows=6000):
    d = np.loadtxt(data, delimiter=",", skiprows=1)
    d = d[np.random.default_rng(0).choice(len(d), min(rows, len(d)), replace=False)]
    x, tau = d[:, :10], d[:, 10:13]
    f = Model(model)
    base = f(x)
    lo, hi = np.percentile(x[:, 0], [1, 99])
    dev = np.zeros_like(base)
    for phi in (-phi_max, -phi_max / 2, phi_max / 2, phi_max):
        keep = (x[:, 0] + phi >= lo) & (x[:, 0] + phi <= hi)
        y = x[keep].copy()
        y[:, 0] += phi
        c, s = np.cos(phi), np.sin(phi)
        y[:, 6], y[:, 7] = c * x[keep, 6] - s * x[keep, 7], s * x[keep, 6] + c * x[keep, 7]
        dev[keep] = np.maximum(dev[keep], np.abs(f(y) - base[keep]))
    err = np.abs(base - tau)
    pct = lambda a, p: " / ".join(f"{v:.3f}" for v in np.percentile(a, p, axis=0))
    print(f"{len(x)} rows of {data}, model {model}")
    print(f"|f - teacher| per joint (Nm): median {pct(err, 50)}, 90 % {pct(err, 90)}")
    print(
        f"|f(turned) - f| per joint, largest over φ in ±{phi_max} rad (Nm): "
        f"median {pct(dev, 50)}, 90 % {pct(dev, 90)}"
    )


if __name__ == "__main__":
    if len(sys.argv) not in (3, 4):
        sys.exit("usage: yaw_symmetry.py MODEL.safetensors DATA.csv [PHI]")
    try:
        main(sys.argv[1], sys.argv[2], *(float(a) for a in sys.argv[3:]))
    except (OSError, ValueError, KeyError) as e:
        sys.exit(f"error: {e}")
