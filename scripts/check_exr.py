#!/usr/bin/env python3
"""Cross-checks EXR files written by btf with the reference OpenEXR library.

Reads lines "PATH X Y R G B" (expected linear RGB at pixel column X, row Y), opens each
file with the Python OpenEXR bindings (`pip install OpenEXR numpy`), and checks that the
values match to half precision and that every value in every file is finite and >= 0.
Run by crates/btf-cli/tests/cli.rs when BTF_CHECK_OPENEXR is set.
"""
import sys
import numpy as np
import OpenEXR

def read(path):
    with OpenEXR.File(path) as f:
        ch = f.channels()
        if "RGB" in ch:
            return ch["RGB"].pixels.astype(np.float64)
        return np.stack([ch[c].pixels.astype(np.float64) for c in "RGB"], axis=-1)

cache, n, worst = {}, 0, 0.0
for line in open(sys.argv[1]):
    path, x, y, *rgb = line.split()
    if path not in cache:
        img = cache[path] = read(path)
        if not np.isfinite(img).all() or (img < 0).any():
            sys.exit(f"{path}: non-finite or negative values")
    got = cache[path][int(y), int(x)]
    want = np.array([float(v) for v in rgb])
    err = np.abs(got - want) / (np.abs(want) + 1e-4)
    worst = max(worst, float(err.max()))
    if (np.abs(got - want) > 1e-3 * np.abs(want) + 1e-7).any():
        sys.exit(f"{path} ({x}, {y}): OpenEXR reads {got}, expected {want}")
    n += 1
print(f"OpenEXR {OpenEXR.__version__} read {len(cache)} files, {n} pixels match (worst relative {worst:.2e})")
