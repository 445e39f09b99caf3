#!/usr/bin/env python3
"""Independent cross-check of a .material file against one of its DFMF state files.

Reads the material with Hugging Face's `safetensors` (numpy flavour), unpacks the state's
eigen-textures and eigen-ABRDFs from their RGBA layers, and compares every channel's full
reconstruction U SxV^T with the one from the DFMF file, parsed here from the layout in
docs/dfmf-format.md without any project code. Exits non-zero on a mismatch.

usage: check_material.py MATERIAL STATE.btf   (the state's name is the file's stem)
"""

import json
import struct
import sys
from pathlib import Path

import numpy as np
from safetensors import safe_open


def read_dfmf(path):
    b = Path(path).read_bytes()
    sig = b[:10]
    assert sig == b"!DFMF08FCR", f"{sig!r}: this check reads the signature Bonn writes"
    rotations = True
    (meta_size,) = struct.unpack_from("<I", b, 10)
    at = 10 + meta_size
    (n_views,) = struct.unpack_from("<I", b, at)
    at += 4
    n_lights = 0
    for _ in range(n_views):
        at += 8
        (n_lights,) = struct.unpack_from("<I", b, at)
        at += 4 + 8 * n_lights
    width, height = struct.unpack_from("<II", b, at)
    at += 8
    if rotations:
        (n_rot,) = struct.unpack_from("<I", b, at)
        at += 4 + 36 * n_rot
    at += 4 + 4 + 12 + 36  # k_max, colour model, mean, matrix
    channels = []
    for _ in range(3):
        size = b[at]
        k, rows, cols = struct.unpack_from("<III", b, at + 1)
        at += 13
        dt = {2: "<f2", 4: "<f4", 8: "<f8"}[size]
        s = np.frombuffer(b, dt, k, at)
        at += size * k
        u = np.frombuffer(b, dt, rows * k, at).reshape(rows, k)
        at += size * rows * k
        sxv = np.frombuffer(b, dt, cols * k, at).reshape(cols, k)
        at += size * cols * k
        channels.append((s, u, sxv))
    assert at == len(b), f"{len(b) - at} trailing bytes"
    return width, height, n_views, n_lights, channels


def unpack(layers, k):
    """[L, ..., 4] -> [n, k]: component 4 l + j sits in lane j of layer l."""
    n_layers = layers.shape[0]
    flat = layers.reshape(n_layers, -1, 4)
    return np.concatenate([flat[l] for l in range(n_layers)], axis=1)[:, :k]


def main():
    material, dfmf_path = sys.argv[1], sys.argv[2]
    state = Path(dfmf_path).stem
    width, height, n_views, n_lights, channels = read_dfmf(dfmf_path)
    with safe_open(material, "np") as f:
        header = json.loads(f.metadata()["btf-material"])
        assert header["format"] == "btf-material", header["format"]
        assert (header["width"], header["height"]) == (width, height)
        assert (header["n_views"], header["n_lights"]) == (n_views, n_lights)
        entry = next(s for s in header["states"] if s["name"] == state)
        for c, (s, u, sxv) in enumerate(channels):
            k = entry["components"][c]
            assert k == len(s), (k, len(s))
            tex = f.get_tensor(f"{state}.c{c}.textures")
            abr = f.get_tensor(f"{state}.c{c}.abrdfs")
            assert tex.shape == ((k + 3) // 4, height, width, 4), tex.shape
            assert abr.shape == ((k + 3) // 4, n_views, n_lights, 4), abr.shape
            mu = unpack(abr, k).astype(np.float64)
            mv = unpack(tex, k).astype(np.float64)
            assert np.array_equal(mu, u.astype(np.float64)), f"channel {c}: U differs"
            assert np.array_equal(mv, sxv.astype(np.float64)), f"channel {c}: SxV differs"
            mine = mu[::97] @ mv.T
            theirs = u[::97].astype(np.float64) @ sxv.astype(np.float64).T
            assert np.array_equal(mine, theirs)
        print(f"ok: state '{state}' of {material} matches {dfmf_path} exactly "
              f"({width} x {height} texels, {n_views} x {n_lights} directions)")


if __name__ == "__main__":
    main()
