"""Digests of the bias model's surface samples and pixel taps, as the reference that their
compiled paths are tested against (``tests/test_rod_radiance.py``).

``compute()`` evaluates :func:`calib.rod_radiance.surface_samples` and
:func:`calib.pixel_response.pixel_taps` on the cases below and returns the SHA-256 of each
output's bytes (values, signs of zero and dtype, so that a digest pins every bit).
``tests/data/surface_reference.json`` holds what ``compute()`` gave with the numpy
implementation, before those paths were compiled (main at f37fb21). The cases: the
illuminations of :mod:`tests.bias_reference` (matte and four glossy finishes) and a
Gaussian sheet, a narrow fan with an offset sheet; the 8-rod placements, lone rods, 40
scattered rows of 1-9 rods (close, merged, occluded and off-sensor rods: the clearance's
culling), each image alone and all in one call; Table 1's cameras and a moved one.
Regenerate it only on purpose:

    .venv/bin/python -m tests.surface_reference
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

REFERENCE = Path(__file__).with_name("data") / "surface_reference.json"


def digest(*arrays) -> str:
    """SHA-256 of the arrays' dtypes, shapes and bytes."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def illuminations():
    """``{name: Illumination}``: :func:`tests.bias_reference.illuminations`, a Gaussian
    sheet (laser 2 off) and the matte rig with 20° fans and 0.3 mm sheet offsets."""
    from calib.lasers import illumination_from_rig
    from calib.rig import load_rig
    from tests.bias_reference import illuminations as base

    out = dict(base())
    out["gaussian"] = illumination_from_rig(load_rig(overrides={"lasers": [
        {"id": 1, "profile": "gaussian"}, {"id": 2, "profile": "gaussian", "power": 0.0}]}))
    m = out["matte"]
    out["fan20"] = dataclasses.replace(m, lasers=tuple(
        dataclasses.replace(las, fan_deg=20.0, offset_mm=0.3) for las in m.lasers))
    return out


def compute():
    """``{key: hex digest}`` of the current code's outputs (module docstring)."""
    from calib.model import TABLE1
    from calib.pixel_response import pixel_taps
    from calib.rod_radiance import surface_samples
    from tests.bias_reference import images, scattered_rows

    ims = images()
    X, Y, label = scattered_rows(ims, seed=11, count=40)
    cams = list(TABLE1) + [TABLE1[0].replace(theta_deg=TABLE1[0].theta_deg + 0.05,
                                             k0=TABLE1[0].k0 * 1.1 + 1e-4)]
    out = {}
    for name, ill in illuminations().items():
        for c, cam in enumerate(cams):
            n_alone = len(ims) if name in ("matte", "gaussian", "fan20") else 10
            for i, (x, y) in enumerate(ims[:n_alone]):
                out[f"{name}/cam{c}/img{i}"] = digest(*surface_samples(cam, x, y, ill))
            v, w, rod = surface_samples(cam, X, Y, ill, image=label)
            out[f"{name}/cam{c}/all"] = digest(v, w, rod)
            good = np.isfinite(v) & (w > 0)
            out[f"{name}/cam{c}/taps"] = digest(*pixel_taps(v[good], w[good],
                                                            ill.psf_sigma_px))
    rng = np.random.default_rng(3)
    v = np.concatenate([rng.uniform(-40, 2100, 20000), np.arange(-10, 10) + 0.5])
    w = rng.uniform(0.0, 2.0, v.size)
    for sigma in (0.0, 0.1, 0.43, 0.8, 2.0):
        out[f"taps/sigma{sigma}"] = digest(*pixel_taps(v, w, sigma))
    return out


if __name__ == "__main__":
    REFERENCE.write_text(json.dumps(compute(), indent=1, sort_keys=True) + "\n")
    print(f"wrote {REFERENCE}")
