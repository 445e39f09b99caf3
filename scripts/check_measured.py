#!/usr/bin/env python3
"""Compares our measured-BRDF evaluation with Mitsuba 3's `measured` plugin (scalar_rgb).

Reads lines `FILE wi.x wi.y wi.z wo.x wo.y wo.z R G B` (ours: f_r cos(theta_o), `wi` the
incident direction) written by crates/btf-synth/tests/measured.rs, evaluates Mitsuba with
`si.wi = wi`, and reports per file the largest relative difference over the values above a
thousandth of the file's largest, and the largest difference relative to that largest
value. Fails above 1e-3 (the aim of the measured-material issue).
"""
import sys
from collections import defaultdict

import mitsuba as mi

mi.set_variant("scalar_rgb")
ctx = mi.BSDFContext()
bsdfs = {}
rows = defaultdict(list)
for line in open(sys.argv[1]):
    parts = line.split()
    name, v = parts[0], [float(x) for x in parts[1:]]
    if name not in bsdfs:
        bsdfs[name] = mi.load_dict({"type": "measured", "filename": name})
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(v[0], v[1], v[2])
    ref = bsdfs[name].eval(ctx, si, mi.Vector3f(v[3], v[4], v[5]))
    rows[name].append((v[6:9], [ref[0], ref[1], ref[2]], v[0:6]))

LIMIT = 1e-3
failed = False
for name, values in rows.items():
    largest = max(max(abs(c) for c in ref) for _, ref, _ in values)
    floor = 1e-3 * largest
    worst_rel, worst_abs, where = 0.0, 0.0, None
    for ours, ref, dirs in values:
        for a, b in zip(ours, ref):
            worst_abs = max(worst_abs, abs(a - b) / largest)
            if abs(b) > floor:
                rel = abs(a - b) / abs(b)
                if rel > worst_rel:
                    worst_rel, where = rel, (dirs, a, b)
    ok = worst_rel < LIMIT
    failed |= not ok
    print(
        f"{name.rsplit('/', 1)[-1]}: {len(values)} pairs, largest f cos {largest:.4g}; "
        f"relative difference at most {worst_rel:.3g} (values above {floor:.3g}), "
        f"absolute at most {worst_abs:.3g} of the largest"
        + ("" if ok else f"; worst at wi, wo = {where[0]}: ours {where[1]:.6g}, Mitsuba {where[2]:.6g}")
    )
print(f"Mitsuba {mi.__version__} scalar_rgb: " + ("FAILED" if failed else "agrees within 1e-3"))
sys.exit(1 if failed else 0)
