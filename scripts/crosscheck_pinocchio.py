#!/usr/bin/env python3
"""Cross-checks reach's arm model against Pinocchio (an independent rigid-body library).

Builds the SPEC §1 arm in Pinocchio (yaw about z, pitch about y, elbow pitch about y at 0.4 m;
uniform 0.4 m / 5 kg rods; an optional point payload at the tip), draws random states, and
compares H (CRBA), h0 (RNEA with zero acceleration), forward dynamics (ABA), the tip Jacobian, the
drift A = J̇q̇ and forward kinematics with reach's values (printed by the `dump_model` example).

    pip install pin
    python3 scripts/crosscheck_pinocchio.py [--samples 2000] [--tol 1e-9]

Exit code 0 when every quantity matches to the tolerance, 1 otherwise, 3 if pinocchio is missing.
"""
import argparse
import json
import subprocess
import sys

import numpy as np

try:
    import pinocchio as pin
except ImportError:
    print("pinocchio is not installed (pip install pin)", file=sys.stderr)
    sys.exit(3)

L, M = 0.4, 5.0


def rod_inertia():
    # Rod along local x: COM at L/2, inertia about the COM diag(0, mL²/12, mL²/12).
    i = M * L * L / 12.0
    return pin.Inertia(M, np.array([L / 2, 0.0, 0.0]), np.diag([0.0, i, i]))


def build(payload):
    model = pin.Model()
    model.gravity.linear = np.array([0.0, 0.0, -9.81])
    j1 = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "yaw")
    model.appendBodyToJoint(j1, pin.Inertia.Zero(), pin.SE3.Identity())
    j2 = model.addJoint(j1, pin.JointModelRY(), pin.SE3.Identity(), "pitch")
    model.appendBodyToJoint(j2, rod_inertia(), pin.SE3.Identity())
    j3 = model.addJoint(
        j2, pin.JointModelRY(), pin.SE3(np.eye(3), np.array([L, 0.0, 0.0])), "elbow"
    )
    forearm = rod_inertia()
    if payload > 0:
        forearm = forearm + pin.Inertia(payload, np.array([L, 0.0, 0.0]), np.zeros((3, 3)))
    model.appendBodyToJoint(j3, forearm, pin.SE3.Identity())
    tip = model.addFrame(
        pin.Frame("tip", j3, 0, pin.SE3(np.eye(3), np.array([L, 0.0, 0.0])), pin.FrameType.OP_FRAME)
    )
    return model, tip


def sample_workspace(rng):
    while True:
        p = rng.uniform([0.0, -0.75, -0.75], [0.75, 0.75, 0.75])
        r = np.linalg.norm(p)
        if p[0] > 0.05 and 0.2 <= r <= 0.75 and np.hypot(p[0], p[1]) >= 0.1:
            return p


def ik(p):
    rho = np.hypot(p[0], p[1])
    c3 = (rho * rho + p[2] * p[2] - 2 * L * L) / (2 * L * L)
    q3 = -np.arccos(np.clip(c3, -1, 1))
    q2 = np.arctan2(-p[2], rho) - np.arctan2(L * np.sin(q3), L + L * np.cos(q3))
    return np.array([np.arctan2(p[1], p[0]), q2, q3])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--tol", type=float, default=1e-9)
    ap.add_argument("--bin", default=None, help="path of the dump_model example binary")
    args = ap.parse_args()
    rng = np.random.default_rng(12345)
    states = []
    for i in range(args.samples):
        q = ik(sample_workspace(rng))
        qd = rng.uniform(-3, 3, 3)
        payload = [0.0, 1.0, 2.0][i % 3]
        states.append((q, qd, payload))
    text = "\n".join(
        " ".join(repr(float(v)) for v in (*q, *qd, payload)) for q, qd, payload in states
    )
    cmd = [args.bin] if args.bin else [
        "cargo", "run", "-q", "--release", "-p", "reach-shared", "--example", "dump_model"
    ]
    out = subprocess.run(cmd, input=text, capture_output=True, text=True, check=True).stdout
    ours = [json.loads(line) for line in out.splitlines()]
    assert len(ours) == len(states)
    models = {p: build(p) for p in (0.0, 1.0, 2.0)}
    worst = {}
    for (q, qd, payload), r in zip(states, ours):
        model, tip = models[payload]
        data = model.createData()
        H = pin.crba(model, data, q)
        H = np.triu(H) + np.triu(H, 1).T
        h0 = pin.rnea(model, data, q, qd, np.zeros(3))
        tau = np.array(r["tau"])
        qdd = pin.aba(model, data, q, qd, tau)
        pin.forwardKinematics(model, data, q, qd, np.zeros(3))
        pin.updateFramePlacements(model, data)
        J = pin.computeFrameJacobian(model, data, q, tip, pin.LOCAL_WORLD_ALIGNED)[:3, :]
        A = pin.getFrameClassicalAcceleration(model, data, tip, pin.LOCAL_WORLD_ALIGNED).linear
        pos = data.oMf[tip].translation
        for name, theirs in (
            ("H", H), ("h0", h0), ("qdd", qdd), ("J", J), ("A", A), ("tip", pos)
        ):
            d = float(np.max(np.abs(np.array(r[name]) - theirs)))
            worst[name] = max(worst.get(name, 0.0), d)
    ok = True
    for name, d in worst.items():
        flag = "ok" if d <= args.tol else "MISMATCH"
        ok &= d <= args.tol
        print(f"{name:4s} max |reach - pinocchio| = {d:.3e}  {flag}")
    print(f"{len(states)} random states, payload 0/1/2 kg, tolerance {args.tol:g}")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
