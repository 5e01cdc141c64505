#!/usr/bin/env python3
"""Σφ² at rest on the target: what one EBP step's loop gain η·Σφ² scales with (docs/adaptation.md).

    reach-controller generate --samples 200000 --seed 5 --fresh-start 1 --out fresh.csv
    python3 scripts/sum_phi2_at_rest.py fresh.csv models/default.safetensors [other.safetensors ...]

Over the rows at rest on the target (|e| < 2 mm, |q̇| < 0.01 rad/s) prints each model's median
and 10th–90th percentile of Σφ² (φ = exp(−γ‖x_n − c‖²), x_n the row normalised as the model
does, SPEC §7). An analysis aid, not part of the service or the tests. Needs numpy, safetensors.
"""
import sys

import numpy as np
from safetensors.numpy import load_file

if len(sys.argv) < 3:
    sys.exit("usage: sum_phi2_at_rest.py DATA.csv MODEL.safetensors [...]")
x = np.loadtxt(sys.argv[1], delimiter=",", skiprows=1)[:, :10]
rest = x[(np.linalg.norm(x[:, 6:9], axis=1) < 2e-3) & (np.linalg.norm(x[:, 3:6], axis=1) < 1e-2)]
if len(rest) == 0:
    sys.exit(f"{sys.argv[1]}: no rows at rest on the target")
for path in sys.argv[2:]:
    m = load_file(path)
    c, g = m["centers"], m["gamma"][0]
    xn = (rest - m["input_mean"]) / m["input_scale"]
    s = []
    for b in np.array_split(xn, max(1, len(xn) // 500)):
        d2 = (b**2).sum(1)[:, None] + (c**2).sum(1)[None, :] - 2 * b @ c.T
        s.append((np.exp(-g * np.maximum(d2, 0)) ** 2).sum(1))
    s = np.concatenate(s)
    print(
        f"{path}: N = {len(c)}, {len(s)} rows at rest: Σφ² median {np.median(s):.0f}, "
        f"p10–p90 {np.percentile(s, 10):.0f}–{np.percentile(s, 90):.0f}"
    )
