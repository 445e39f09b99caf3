#!/usr/bin/env python3
"""How far a measured BRDF is from reciprocal: per ring of view elevation, the relative RMS
difference of f_r(l -> v) and f_r(v -> l) over seeded random lights up to 80 degrees,
evaluated by Mitsuba 3's `measured` plugin (scalar_rgb; ours agrees with it within 1e-4,
crates/btf-synth/tests/measured.rs). The resampler's reciprocal estimate assumes this is
small against its interpolation error (docs/resampling.md, "Measured materials").

Usage: python3 scripts/measured_reciprocity.py testdata/measured-brdf/*.bsdf
"""
import math
import random
import sys

import mitsuba as mi

mi.set_variant("scalar_rgb")
CTX = mi.BSDFContext()
RINGS = [0, 11, 23.5, 30, 37.5, 45, 52.5, 60, 67.5, 75]
PAIRS_PER_RING = 400


def direction(theta_deg, phi_deg):
    t, p = math.radians(theta_deg), math.radians(phi_deg)
    return mi.Vector3f(math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t))


def f_r(bsdf, incident, outgoing):
    si = mi.SurfaceInteraction3f()
    si.wi = incident
    value = bsdf.eval(CTX, si, outgoing)  # f_r cos(theta_outgoing)
    return [value[c] / outgoing[2] for c in range(3)]


for name in sys.argv[1:]:
    bsdf = mi.load_dict({"type": "measured", "filename": name})
    rng = random.Random(1)
    cells = []
    for theta_v in RINGS:
        diff2 = norm2 = 0.0
        for _ in range(PAIRS_PER_RING):
            v = direction(theta_v, rng.uniform(0, 360))
            cos_l = rng.uniform(math.cos(math.radians(80)), 1.0)
            l = direction(math.degrees(math.acos(cos_l)), rng.uniform(0, 360))
            forward, swapped = f_r(bsdf, l, v), f_r(bsdf, v, l)
            diff2 += sum((a - b) ** 2 for a, b in zip(forward, swapped))
            norm2 += sum(a * a for a in forward)
        cells.append(f"{theta_v}:{math.sqrt(diff2 / norm2):.3f}")
    print(name.rsplit("/", 1)[-1], " ".join(cells))
