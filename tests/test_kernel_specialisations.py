"""Each numba kernel compiles one specialisation, whether its caller's arrays are writable or
not (calib.numba_cache.readonly): on a fresh clone a second one cost ~5 s of compile for the
triangulation kernel alone."""

import numpy as np
import pandas as pd
from numba.core.registry import CPUDispatcher

from calib import lens, projection, refine, triangulate
from calib.projection import project
from calib.triangulate import triangulate as tri
from experiments import rendered


def _variants(a):
    # the same values as a writable array, a read-only copy, a pandas column, a broadcast
    a = np.asarray(a, dtype=float)
    ro = a.copy()
    ro.flags.writeable = False
    return [a.copy(), ro, pd.Series(a).to_numpy(), np.broadcast_to(a, a.shape)]


def test_one_specialisation_per_kernel():
    c1, c2 = rendered.load_rig(None).cameras
    coeffs = lens.eq7_coeffs(c1.k)
    for i, arr in enumerate(_variants([c1.u0_px, c1.u0_px + 10.0])):
        tri(c1, c2, arr, arr, on_invalid="nan")
        project(c1, arr, arr + 1000.0)
        project(c1, arr, arr + 1000.0, lens_coeffs=_variants(coeffs)[i])
        lens.undistort(c1, arr, coeffs)
        lens.invert(coeffs, arr * 0.0)
        refine.residual_jacobian(_variants(c1.to_vector())[i], c1.sign, arr, arr + 1000.0, arr)
    kernels = {f"{m.__name__}.{k}": v for m in (triangulate, projection, lens)
               for k, v in vars(m).items() if isinstance(v, CPUDispatcher) and v.signatures}
    assert len(kernels) >= 6        # triangulation, both projections, inversion, Eq. 14's two
    for name, kernel in kernels.items():
        assert len(kernel.signatures) == 1, (name, kernel.signatures)


def test_one_specialisation_per_bias_model_kernel():
    # the detector on a predicted line, the rod alignments, the glossy shading and the
    # pixel taps, called with writable, read-only, pandas and broadcast arrays
    import dataclasses

    from calib import line_kernel, microfacet, pixel_response, rod_alignment, rod_radiance
    from calib.detector_params import DEFAULT_DETECTOR
    from calib.lasers import illumination_from_rig
    from calib.line_kernel import line_spots
    from calib.pixel_response import pixel_taps
    from calib.rod_alignment import affine_alignments, shift_alignment
    from calib.rod_radiance import surface_samples
    from calib.rod_surface import RodSurface

    rig = rendered.load_rig(None)
    ill = dataclasses.replace(illumination_from_rig(rig), surface=RodSurface(
        "metal", 0.3, (2.9,) * 3, (3.0,) * 3))
    line = np.zeros(300)
    line[100:110] = 1.0
    for arr, pk in zip(_variants(line), _variants([0.0, 12.0, 30.0])):
        line_spots(arr, pk[:1], pk[1:2], DEFAULT_DETECTOR)
        shift_alignment(pk, pk + 1.0, 3.0)
        affine_alignments(pk, pk + 1.0, 3.0, DEFAULT_DETECTOR)
        surface_samples(rig.cameras[0], pk, pk + 1000.0, ill)
        pixel_taps(pk, pk + 1.0, 0.8)
    # each module's own kernels (the ones it imports are called from tests with any array)
    kernels = {f"{m.__name__}.{k}": v for m in (line_kernel, microfacet, pixel_response,
                                                 rod_alignment, rod_radiance)
               for k, v in vars(m).items() if isinstance(v, CPUDispatcher) and v.signatures
               and v.py_func.__module__ == m.__name__}
    assert {"calib.line_kernel._spots", "calib.microfacet.ggx_lobe",
            "calib.rod_radiance._half_cosines", "calib.rod_radiance._lit_terms",
            "calib.rod_radiance._weights", "calib.pixel_response._taps_kernel",
            "calib.rod_alignment._scored_hypotheses",
            "calib.rod_alignment._align_each", "calib.rod_alignment._shift_kernel"} <= set(kernels)
    for name, kernel in kernels.items():
        assert len(kernel.signatures) == 1, (name, kernel.signatures)
