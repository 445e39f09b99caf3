#!/usr/bin/env python3
"""Writes the seed corpus of the fuzz targets (fuzz/corpus/<target>/), small valid inputs
the fuzzer mutates from. Run from the repository root; the files are committed.

- dfmf: a 1 x 1 texel DFMF file with one view, one light and K = 1 per channel, half floats,
  laid out as docs/dfmf-format.md says.
- material: a btf-material with one initial state, 1 x 1 texels, one direction and a 2 x 2
  lookup table (docs/material-format.md), written with Hugging Face's safetensors.
- manifest, config: the committed example manifest, the default material config and scene.
- exr: a 2 x 2 half-float RGB EXR written with the reference OpenEXR library.
- scene: the default plane scene.
- height_map: a 64 x 64 float `Z` map written with the reference OpenEXR library, and the
  same as a 16-bit greyscale PNG written here with zlib (the fuzz entry reads each input as
  both).
- http_head: request heads as a browser sends them to `btf web`.

And the regressions of the height-map reader (fuzz/regressions/height_map/): an EXR of 600
channels at the manifest's 64 x 64 (refused from its header before anything is decoded; it
used to take 600 channels' worth of memory, or abort under a memory limit).
"""

import json
import shutil
import struct
from pathlib import Path

import numpy as np

root = Path("fuzz/corpus")
for t in ["dfmf", "material", "manifest", "config", "exr", "scene", "height_map", "http_head"]:
    (root / t).mkdir(parents=True, exist_ok=True)

# DFMF
meta = struct.pack("<I", 4)
for text in [b"fuzz seed", b"", b""]:
    meta += text.ljust(80, b"\0")
meta += struct.pack("<f3fI", 1.0, 1.0, 1.0, 1.0, 1)
meta += struct.pack("<I", 0)
meta += struct.pack("<I", 3) + b"".join(struct.pack("<I", 1) + c for c in [b"Y", b"U", b"V"])
body = struct.pack("<I", 1) + struct.pack("<ff", 0.0, 0.0) + struct.pack("<I", 1) + struct.pack("<ff", 0.0, 0.0)
body += struct.pack("<II", 1, 1) + struct.pack("<I", 0) + struct.pack("<I", 1) + struct.pack("<i", 11)
body += struct.pack("<3f", 0, 0, 0) + struct.pack("<9f", 1, 0, 0, 0, 1, 0, 0, 0, 1)
for value in [-1.5, 0.1, 0.2]:
    body += struct.pack("<B", 2) + struct.pack("<III", 1, 1, 1)
    body += np.array([1.0, 1.0, value], dtype="<f2").tobytes()
dfmf = b"!DFMF08FCR" + struct.pack("<I", 4 + len(meta)) + meta + body
(root / "dfmf" / "tiny.btf").write_bytes(dfmf)

# material
from safetensors.numpy import save_file

header = {
    "format": "btf-material", "version": 1, "name": "seed", "description": "",
    "dominant_direction_deg": None, "symmetry": "isotropic", "width": 1, "height": 1,
    "colour_model": 11, "channel_names": ["Y", "U", "V"], "cosine_flag": 1, "ppmm": 1.0,
    "n_views": 1, "n_lights": 1, "lookup_resolution": 2,
    "states": [{"name": "initial", "kind": "initial", "brush_angle_deg": 0.0,
                "components": [1, 1, 1], "dtypes": ["F16", "F16", "F16"], "bytes": 60,
                "source": "tiny.btf"}],
    "provenance": {},
}
tensors = {
    "grid.views": np.zeros((1, 2), "<f4"),
    "grid.lights": np.zeros((1, 2), "<f4"),
}
for g in ["views", "lights"]:
    tensors[f"lookup.{g}.indices"] = np.zeros((2, 2, 4), "<u4")
    w = np.zeros((2, 2, 4), "<f4")
    w[..., 0] = 1.0
    tensors[f"lookup.{g}.weights"] = w
for c, v in enumerate([-1.5, 0.1, 0.2]):
    tensors[f"initial.c{c}.textures"] = np.array([[[[v, 0, 0, 0]]]], "<f2")
    tensors[f"initial.c{c}.abrdfs"] = np.array([[[[1, 0, 0, 0]]]], "<f2")
    tensors[f"initial.c{c}.singular_values"] = np.array([1.0], "<f4")
save_file(tensors, str(root / "material" / "tiny.material"),
          metadata={"btf-material": json.dumps(header)})

# TOML inputs
shutil.copy("testdata/lab-example/manifest.toml", root / "manifest" / "lab-example.toml")
shutil.copy("configs/materials/velvet-default.toml", root / "config" / "velvet-default.toml")
shutil.copy("configs/scenes/velvet-plane.toml", root / "scene" / "velvet-plane.toml")

# EXR
import OpenEXR

pixels = np.array([[[0.1, 0.2, 0.3], [1.0, 2.0, 3.0]], [[0.0, 0.5, 1e4], [1e-4, 1.0, 0.0]]], "<f2")
with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                  {"RGB": pixels}) as f:
    f.write(str(root / "exr" / "tiny.exr"))
# Height maps
import zlib

yy, xx = np.mgrid[0:64, 0:64]
heights = (0.5 * np.sin(xx / 5.0) * np.cos(yy / 7.0)).astype("<f4")
with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                  {"Z": heights}) as f:
    f.write(str(root / "height_map" / "tiny.exr"))


def png16(path, grey):
    h, w = grey.shape
    rows = b"".join(b"\0" + grey[j].astype(">u2").tobytes() for j in range(h))
    chunk = lambda kind, data: (struct.pack(">I", len(data)) + kind + data
                                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))
    Path(path).write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 0, 0, 0, 0))
                           + chunk(b"IDAT", zlib.compress(rows, 9)) + chunk(b"IEND", b""))


png16(root / "height_map" / "tiny.png", ((heights + 2.0) / 4.0 * 65535).astype(np.uint16))
regressions = Path("fuzz/regressions/height_map")
regressions.mkdir(parents=True, exist_ok=True)
many = {f"c{i:03}": np.zeros((64, 64), "<f2") for i in range(600)}
with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, many) as f:
    f.write(str(regressions / "600-channels.exr"))

# HTTP request heads
(root / "http_head" / "range.txt").write_bytes(
    b"GET /velvet-default.material HTTP/1.1\r\nHost: 127.0.0.1:8080\r\nRange: bytes=0-65535\r\n"
    b"If-Range: \"1-2-3-4.5\"\r\nUser-Agent: Mozilla/5.0\r\nAccept: */*\r\n\r\n")
(root / "http_head" / "page.txt").write_bytes(
    b"HEAD /?material=x HTTP/1.1\r\nHost: localhost:8080\r\nConnection: keep-alive\r\n\r\n")

print("wrote", sorted(str(p) for p in root.rglob("*") if p.is_file()))
