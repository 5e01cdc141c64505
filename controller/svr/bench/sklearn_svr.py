#!/usr/bin/env python3
"""scikit-learn SVR (C LIBSVM) on the data written by `examples/compare.rs`.

Usage: python3 sklearn_svr.py WORKDIR

Reads WORKDIR/meta.json, x.f64 (n*d little-endian f64, row-major) and
y0.f64..y2.f64; trains one sklearn.svm.SVR per output sequentially with the
same gamma, C, epsilon, tol, cache_size and shrinking; writes
WORKDIR/result.json with the total fit time, and per output the support
indices, dual coefficients (beta = alpha - alpha*), intercept and the
objective LIBSVM printed ("obj = ...", captured from its verbose output).
If WORKDIR/result.json already holds the result for the same data and
parameters (same sha256 of meta.json and the data files), it is reused; if
another instance is fitting the same data (WORKDIR/running.<sha>), this one
waits for it. That lets a long sklearn run be started ahead of, or in
parallel with, `examples/compare.rs`.
Dev-only; needs numpy and scikit-learn (pip install scikit-learn).
"""

import hashlib
import json
import os
import re
import sys
import tempfile
import time

import numpy as np
import sklearn
from sklearn.svm import SVR


def fit_capturing_libsvm_output(model, x, y):
    """Fit with verbose=True and capture LIBSVM's C-level stdout."""
    sys.stdout.flush()
    saved = os.dup(1)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 1)
        try:
            t0 = time.perf_counter()
            c0 = time.process_time()
            model.fit(x, y)
            dt = time.perf_counter() - t0
            cpu = time.process_time() - c0
        finally:
            os.dup2(saved, 1)
            os.close(saved)
        tmp.seek(0)
        text = tmp.read().decode(errors="replace")
    m = re.findall(r"obj = (-?[0-9.eE+-]+)", text)
    return dt, cpu, (float(m[-1]) if m else None)


def data_sha(wd):
    h = hashlib.sha256()
    for name in ["meta.json", "x.f64", "y0.f64", "y1.f64", "y2.f64"]:
        with open(os.path.join(wd, name), "rb") as f:
            h.update(f.read())
    return h.hexdigest()


def cached(wd, sha):
    try:
        r = json.load(open(os.path.join(wd, "result.json")))
    except (OSError, ValueError):
        return False
    return r.get("data_sha") == sha


def main():
    wd = sys.argv[1]
    sha = data_sha(wd)
    lock = os.path.join(wd, f"running.{sha[:16]}")
    while not cached(wd, sha) and os.path.exists(lock):
        time.sleep(5)
    if cached(wd, sha):
        print("reusing result.json for the same data", file=sys.stderr)
        return
    open(lock, "w").close()
    try:
        fit_all(wd, sha)
    finally:
        os.remove(lock)


def fit_all(wd, sha):
    meta = json.load(open(os.path.join(wd, "meta.json")))
    n, d = meta["n"], meta["d"]
    x = np.fromfile(os.path.join(wd, "x.f64"), dtype="<f8").reshape(n, d)
    outputs = []
    total = 0.0
    total_cpu = 0.0
    for o in range(3):
        y = np.fromfile(os.path.join(wd, f"y{o}.f64"), dtype="<f8")
        model = SVR(
            kernel="rbf",
            gamma=meta["gamma"],
            C=meta["C"],
            epsilon=meta["epsilon"],
            tol=meta["tol"],
            cache_size=meta["cache_size"],
            shrinking=meta["shrinking"],
            verbose=True,
        )
        dt, cpu, obj = fit_capturing_libsvm_output(model, x, y)
        total += dt
        total_cpu += cpu
        outputs.append(
            {
                "seconds": dt,
                "support": [int(i) for i in model.support_],
                "dual_coef": [float(c) for c in model.dual_coef_[0]],
                "intercept": float(model.intercept_[0]),
                "obj": obj,
            }
        )
        print(f"output {o}: {dt:.2f} s, {len(model.support_)} SVs, obj {obj}", file=sys.stderr)
    json.dump(
        {
            "version": sklearn.__version__,
            "seconds": total,
            "cpu_seconds": total_cpu,
            "data_sha": sha,
            "outputs": outputs,
        },
        open(os.path.join(wd, "result.json"), "w"),
    )


if __name__ == "__main__":
    main()
