"""Defaults of the paper's set-up that code outside the rig file needs, each defined once.

``scenes/default.toml`` is the rig; these are the same values for the API and CLI
defaults that must not read it (``tests/test_rig.py`` checks that they agree).
No imports: the CLI's top level may use them without loading numpy.
Units: ``docs/conventions.md``.
"""

#: Sensor width of the paper's cameras ("2048 x 300 images"), px.
DEFAULT_WIDTH_PX = 2048
#: Gaussian PSF sigma along the line of the default rig ([sensor] psf_sigma_px), px.
DEFAULT_PSF_SIGMA_PX = 0.8
#: Rod diameter of the default target ([target] rod_diameter_mm), mm.
DEFAULT_ROD_DIAMETER_MM = 10.0
#: Default bound on a rod's predicted shadow bias in ``linescan plan``, px: twice the Monte
#: Carlo floor of a detected centre (0.05 px RMS at 256 spp, docs/rendering.md).
PLAN_BIAS_BOUND_PX = 0.1
