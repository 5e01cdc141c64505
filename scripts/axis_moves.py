#!/usr/bin/env python3
"""axis_moves.py DIR: writes DIR/m00.toml ... m39.toml, 40 single moves from rest (SPEC §7
scenarios, frozen) that start near the yaw axis (within 0.3 m of it, at least 0.4 m above or
below the shoulder) and are at least 0.8 m long; targets uniform in the workspace (2 cm margin),
C uniform in [450, 850]. Seeded (random.Random(4242)): the held-out set that screened the DAgger
rounds of `train --dagger-axis` (docs/learning.md, R9a). Python's generator, not the recipe's
ChaCha8, so no recipe draws these moves."""
import math
import random
import sys

out = sys.argv[1] if len(sys.argv) > 1 else "."
rng = random.Random(4242)


def inside(p):
    x, y, z = p
    n = math.sqrt(x * x + y * y + z * z)
    return x > 0.07 and 0.22 <= n <= 0.73 and math.hypot(x, y) >= 0.12


def sample():
    while True:
        p = (rng.random() * 0.75, (2 * rng.random() - 1) * 0.75, (2 * rng.random() - 1) * 0.75)
        if inside(p):
            return p


k = 0
while k < 40:
    s = sample()
    if math.hypot(s[0], s[1]) > 0.3 or abs(s[2]) < 0.4:
        continue
    t = sample()
    if math.dist(s, t) < 0.8:
        continue
    c = rng.randint(450, 850)
    with open(f"{out}/m{k:02d}.toml", "w") as f:
        f.write(
            f"rate_hz = 1000\nstart = [{s[0]!r}, {s[1]!r}, {s[2]!r}]\nadapt = false\n\n"
            f"[[move]]\ntarget = [{t[0]!r}, {t[1]!r}, {t[2]!r}]\ndamping = {c}.0\n"
            "payload_kg = 0.0\nswitch_within_m = 0.0\ntimeout_s = 8.0\n"
        )
    k += 1
