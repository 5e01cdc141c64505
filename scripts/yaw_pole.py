#!/usr/bin/env python3
"""Does a network fit the yaw torque better as τ1·ρ (the pole at the yaw axis taken out)?

The teacher's yaw torque (SPEC §2) goes as 1/ρ where the tip passes the yaw axis: the yaw column
of (mJ)⁻¹ does, for the tip's signed distance ρ = 0.4 (cos q2 + cos(q2 + q3)) m from the axis.
`rewrite` writes a copy of a `reach-controller generate` CSV whose tau1 column is τ1·ρ/0.4 m
(smooth through the axis); `compare` prints, by |ρ|, the RMS τ1 error on the rows of held-out
CSVs of a model fitted on the plain data and one fitted on the rewritten data (its τ1 divided
back by ρ/0.4 m, |ρ| floored at 2 cm, then clipped to ±80 Nm like every torque).

    reach-controller generate --samples 1000000 --seed 1 --stride 25 --out base.csv
    python3 scripts/yaw_pole.py rewrite base.csv scaled.csv
    reach-controller fit --data base.csv --train-size 20000 --gamma 0.02 \\
        --epsilon-nm 0.03,0.063,0.01 --input-weights 2,3,2.5,0.7,0.7,0.7,0.5,0.5,0.5,1 \\
        --input-frame arm --out plain.safetensors      # and the same with scaled.csv
    reach-controller generate --samples 300000 --seed 2 --stride 25 --out held.csv
    python3 scripts/yaw_pole.py compare plain.safetensors scaled.safetensors held.csv

An analysis aid (docs/learning.md, "The yaw torque times the tip's distance from the axis"), not
part of the service or the tests. Needs numpy and safetensors.
"""
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from rbf_model import Model  # noqa: E402

LINK = 0.4  # m, both links (SPEC §1)
RHO_REF = 0.4  # m, the scale τ1·ρ is divided by, so that it stays near τ1's size
RHO_FLOOR = 0.02  # m
BANDS = [(0, 0.1), (0.1, 0.15), (0.15, 0.2), (0.2, 0.3), (0.3, 0.5), (0.5, 0.8)]
HEADER = "q1,q2,q3,qd1,qd2,qd3,e1,e2,e3,damping,tau1,tau2,tau3"


def rho(d):
    """The tip's signed distance from the yaw axis of each row (m)."""
    return LINK * (np.cos(d[:, 1]) + np.cos(d[:, 1] + d[:, 2]))


def load(path):
    return np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def rewrite(src, dst):
    d = load(src)
    d[:, 10] *= rho(d) / RHO_REF
    np.savetxt(dst, d, delimiter=",", header=HEADER, comments="", fmt="%.17g")
    print(f"{len(d)} rows written to {dst}; {np.mean(np.abs(rho(d)) < 0.15):.1%} within 0.15 m")


def compare(plain, scaled, held):
    plain, scaled = Model(plain), Model(scaled)
    for path in held:
        d = load(path)
        r, x, y = rho(d), d[:, :10], d[:, 10]
        p = np.clip(plain(x)[:, 0], -80, 80)
        r_floor = np.where(np.abs(r) < RHO_FLOOR, np.copysign(RHO_FLOOR, r), r)
        s = np.clip(scaled(x)[:, 0] * RHO_REF / r_floor, -80, 80)
        print(path)
        for lo, hi in BANDS:
            m = (np.abs(r) >= lo) & (np.abs(r) < hi)
            if m.any():
                rp = np.sqrt(np.mean((p[m] - y[m]) ** 2))
                rs = np.sqrt(np.mean((s[m] - y[m]) ** 2))
                print(f"  |rho| {lo:.2f}-{hi:.2f} m, {m.sum():6d} rows: tau1 RMS plain {rp:7.3f} Nm, scaled {rs:7.3f} Nm")


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "rewrite":
        rewrite(sys.argv[2], sys.argv[3])
    elif len(sys.argv) >= 5 and sys.argv[1] == "compare":
        compare(sys.argv[2], sys.argv[3], sys.argv[4:])
    else:
        sys.exit(__doc__)
