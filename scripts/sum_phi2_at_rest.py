#!/usr/bin/env python3
"""Σφ² at rest on the target: what one EBP step's loop gain η·Σφ² scales with (docs/adaptation.md).

    reach-controller generate --samples 200000 --seed 5 --fresh-start 1 --out fresh.csv
    python3 scripts/sum_phi2_at_rest.py fresh.csv models/default.safetensors [other.safetensors ...]

Over the rows at rest on the target (|e| < 2 mm, |q̇| < 0.01 rad/s) prints each model's median
and 10th–90th percentile of Σφ² (φ = exp(−γ‖x_n − c‖²), x_n the row normalised as the model
does, SPEC §7). An analysis aid, not part of the service or the tests. Needs numpy, safetensors.
"""
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from rbf_model import Model  # noqa: E402

if len(sys.argv) < 3:
    sys.exit("usage: sum_phi2_at_rest.py DATA.csv MODEL.safetensors [...]")
x = np.loadtxt(sys.argv[1], delimiter=",", skiprows=1)[:, :10]
rest = x[(np.linalg.norm(x[:, 6:9], axis=1) < 2e-3) & (np.linalg.norm(x[:, 3:6], axis=1) < 1e-2)]
if len(rest) == 0:
    sys.exit(f"{sys.argv[1]}: no rows at rest on the target")
for path in sys.argv[2:]:
    m = Model(path)
    s = np.concatenate([(p**2).sum(1) for _, p in m.phi(rest)])
    print(
        f"{path}: N = {len(m.centers)}, {len(s)} rows at rest: Σφ² median {np.median(s):.0f}, "
        f"p10–p90 {np.percentile(s, 10):.0f}–{np.percentile(s, 90):.0f}"
    )
