#!/usr/bin/env python3
"""Independent check of a synthetic capture with the reference OpenEXR library.

Opens images of a capture folder with the Python OpenEXR bindings (not the Rust `exr`
crate that wrote them), checks that every value is finite and non-negative, and writes a
contact sheet PNG (one row per state, columns = cameras, for a few LEDs) to look at.

    pip install OpenEXR numpy
    python3 scripts/exr_contact_sheet.py OUT_DIR sheet.png
"""
import sys, zlib, struct, pathlib
import numpy as np
import OpenEXR

def read(path):
    with OpenEXR.File(str(path)) as f:
        ch = f.channels()
        if "RGB" in ch:  # the bindings group R, G, B into one interleaved channel
            return ch["RGB"].pixels.astype(np.float64)
        return np.stack([ch[c].pixels.astype(np.float64) for c in "RGB"], axis=-1)

def write_png(path, rgb8):
    h, w, _ = rgb8.shape
    raw = b"".join(b"\x00" + rgb8[y].tobytes() for y in range(h))
    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xffffffff)
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b"")
    pathlib.Path(path).write_bytes(png)

out = pathlib.Path(sys.argv[1])
states = sorted(p.parent for p in out.glob("*/manifest.toml"))
leds = [0, 60, 120, 190]
rows, n_checked, bad = [], 0, 0
for state in states:
    for led in leds:
        tiles = []
        for cam in range(11):
            img = read(state / f"rot00/cam{cam:02}/led{led:03}.exr")
            n_checked += 1
            bad += int((~np.isfinite(img)).sum() + (img < 0).sum())
            tiles.append(img)
        rows.append(np.concatenate(tiles, axis=1))
sheet = np.concatenate(rows, axis=0)
peak = np.percentile(sheet[sheet > 0], 99.5) if (sheet > 0).any() else 1.0
tone = np.clip(sheet / peak, 0, 1) ** (1 / 2.2)
write_png(sys.argv[2], (tone * 255 + 0.5).astype(np.uint8))
print(f"{n_checked} images read with OpenEXR {OpenEXR.__version__}: {bad} non-finite or negative values")
print(f"states: {[s.name for s in states]}; sheet {sheet.shape[1]}x{sheet.shape[0]} -> {sys.argv[2]}")
