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
#: Pixel noise of Table 1's observations, px: the i.i.d. sigma whose expected reprojection
#: RMS is Table 1's 0.40 px (sigma sqrt((56 - 8) / 56) = 0.398 px; docs/experiments.md).
DEFAULT_SIGMA_PX = 0.43
#: Default of ``--placement-sigma-mm`` (``placement_sigma_mm``): ``"auto"``, the prior σ S of
#: the placements estimated from the data (REML, :mod:`calib.placement_prior`). Ours, from
#: reports/placement_auto.md: it costs an exact map 0.3 % (a stated 0.5 mm: 20–33 %), is
#: within 1–2 % of being told the true scatter at 0.1–0.5 mm, and its predicted σ holds.
DEFAULT_PLACEMENT_SIGMA = "auto"
#: The stated placement tolerance where ``auto`` starts (and the issue's former default),
#: prior σ of each translation's offset per axis, mm. Ours, from the issue: placing a 700 mm
#: target by hand against stops or marks to a few tenths of a mm; the rotation's σ is S over
#: its half-length.
DEFAULT_PLACEMENT_SIGMA_MM = 0.5
#: Default least distance in ``linescan plan`` between two rods' images, px.
PLAN_GAP_PX = 15.0
# -- the detector (calib.detector_params.DetectorParams; meaning: docs/detection.md) --------
#: A peak's least height and prominence above the background, in noise sigmas.
DETECT_MIN_SNR = 6.0
#: ... and as a fraction of the highest peak of the line (what matters on noise-free lines).
DETECT_MIN_REL_PROMINENCE = 0.02
#: The estimation window runs while the residual exceeds this many noise sigmas ...
DETECT_WINDOW_SNR = 3.0
#: ... and this fraction of the spot's height ...
DETECT_WINDOW_REL = 0.02
#: ... plus this many pixels on each side, px.
DETECT_WINDOW_MARGIN_PX = 2
#: Spots (or predicted rods) closer than this are flagged ambiguous ("close"), px.
DETECT_MIN_SEPARATION_PX = 6.0
#: Two spots whose valley stays above this fraction of the lower one are "merged".
DETECT_MERGE_VALLEY = 0.5
#: With three spots or more, a FWHM above this times the median is "wide" (two in one).
DETECT_MAX_WIDTH_RATIO = 1.6
#: Window of the background's running median and local line fit, px.
DETECT_BACKGROUND_WINDOW_PX = 101
# -- matching spots to rods under a design camera's error (calib.rod_alignment) -------------
#: Largest common shift of the predicted pattern searched, px. Our choice: the default rig
#: rendered at the typical camera tolerances (calib.tolerances.TYPICAL: 10 mm, 0.3 deg,
#: 1.5 %, 8 px; 16 spp, seeds 1-4) moved the pattern by up to 42 px from the design cameras.
MATCH_MAX_SHIFT_PX = 50.0
#: Largest stretch |b - 1| of the predicted pattern searched. Our choice: the same renders
#: stretched it by up to 8 % (a short pattern, ~150 px, whose depth a 10 mm error changes).
MATCH_MAX_SCALE = 0.10
#: (shift, scale) candidates refined per image: the best of the one- and two-anchor guesses
#: by a nearest-rod score. Our choice: distinct assignments are few (the true one and its
#: neighbours one rod off); 12 leaves room for them and costs ~ms per image.
MATCH_CANDIDATES = 12
#: Two assignments whose costs (sum of squared residuals after their own shift and scale,
#: plus gate^2 per spot or rod left over) differ by less than this squared are "about equally
#: good": the rods they label differently are flagged ambiguous ("label"), px. Our choice:
#: well above a rendered spot's error after the fit (<= 0.5 px), well under a rod spacing.
MATCH_AMBIGUITY_PX = 3.0

#: How far outside the calibrated field (the calibration points' bounding box) a measured
#: point is flagged, as a fraction of the field's size per axis. Our choice: there the
#: distortion polynomial (Eq. 7) is extrapolated past where any calibration point fixed it,
#: and its error grows with the cube of the distance (k2's term).
FIELD_MARGIN = 0.10
