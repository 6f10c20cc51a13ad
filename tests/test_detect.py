"""Detection on synthetic line profiles with known centres (no rendering).

Spots are integrated exactly over each pixel ``[i - 0.5, i + 0.5]`` (pixel convention
of docs/conventions.md), so the true centre is known exactly. Noisy tests repeat
trials with random sub-pixel phases and check (a) the mean error against 3 standard
errors and (b) the spread against linear error propagation of the pixel noise
through the estimator itself.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pandas as pd
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import ndimage, special

from calib.detect import detect_line, estimate_centre
from calib.detect_dir import detect_directory, read_targets
from calib.errors import ImageError, InputError, LinescanError
from calib.line_image import load_line_image, read_line_image
from calib.model import TABLE1, project
from calib.rod_matching import detect_image, match_rods, occluded_rods
from tests.helpers import gauss_px, make_dir, noisy_image, rod_image

# -- synthetic spots ------------------------------------------------------------------------


def tophat_px(W, c, half_width, s_psf, height):
    """Top-hat [c - hw, c + hw] blurred by a Gaussian PSF, integrated over each pixel."""
    x = np.arange(W, dtype=float)

    def G(t):  # antiderivative of the normal CDF
        return t * special.ndtr(t) + np.exp(-0.5 * t * t) / math.sqrt(2 * math.pi)

    def cdf_int(edge):  # ∫_{x-.5}^{x+.5} Φ((u - edge)/s) du
        return s_psf * (G((x + 0.5 - edge) / s_psf) - G((x - 0.5 - edge) / s_psf))

    return height * (cdf_int(c - half_width) - cdf_int(c + half_width))


def lit_arc_eccentricity(beta_rad):
    """Intensity centroid of the lit, visible arc of a Lambertian rod, in rod radii."""
    b = beta_rad
    return (2 / 3) * math.sin(b) * (1 + math.cos(b)) / (math.sin(b) + (math.pi - b) * math.cos(b))


def lit_arc_px(W, c, radius_px, beta_rad, s_psf, height, oversample=64):
    """Lit arc of a Lambertian rod (axis at c) lit from angle(s) beta off the view direction.

    ``beta_rad`` is one angle or a tuple (one per laser, equal irradiance). Returns the
    pixel values and the first moment of the continuous profile (the value the
    centroid estimates), computed on the same fine grid.
    """
    h = 1.0 / oversample
    u = np.arange(-0.5 + h / 2, W - 0.5, h)
    psi = np.arcsin(np.clip((u - c) / radius_px, -1, 1))
    inside = np.abs(u - c) < radius_px
    f = sum(np.where(inside, np.clip(np.cos(psi - b), 0, None), 0.0)
            for b in np.atleast_1d(beta_rad))
    f = ndimage.gaussian_filter1d(f, s_psf * oversample, mode="constant", truncate=8)
    moment = float((u * f).sum() / f.sum())
    return height * f.reshape(W, oversample).mean(axis=1), moment


def noisy_profile(mean_e, rows, read_e, rng):
    """Row average of ``rows`` independent Poisson + Gaussian rows, drawn exactly."""
    return (rng.poisson(mean_e * rows) / rows
            + rng.normal(0.0, read_e / math.sqrt(rows), mean_e.shape))


def predicted_std(y_clean, x, estimator, var):
    """Linear propagation of per-pixel variances through the estimator (numerical gradient)."""
    c0 = estimate_centre(y_clean, x, estimator)
    g = np.empty(y_clean.size)
    eps = 1e-4 * y_clean.max()
    for i in range(y_clean.size):
        yp, ym = y_clean.copy(), y_clean.copy()
        yp[i] += eps
        ym[i] -= eps
        g[i] = (estimate_centre(yp, x, estimator) - estimate_centre(ym, x, estimator)) / (2 * eps)
    return c0, math.sqrt(float((g * g * var).sum()))


# -- noise-free: exact recovery ------------------------------------------------------------


@pytest.mark.parametrize("s", [0.8, 1.5, 3.0])
def test_gaussian_fit_exact_on_noise_free_spots(s, rng):
    W = 2048
    cs = np.sort(rng.uniform(40, W - 40, 6))
    cs = cs[np.concatenate([[True], np.diff(cs) > 30])]
    prof = sum(gauss_px(W, c, s, 3000.0) for c in cs) + 20 + 0.013 * np.arange(W)
    d = detect_line(prof, estimator="gaussian")
    assert len(d) == len(cs)
    np.testing.assert_allclose(d["u_px"], cs, rtol=0, atol=1e-8)
    assert not d["ambiguous"].any() and not d["saturated"].any()


@pytest.mark.parametrize("estimator", ["centroid", "parabola", "gaussian"])
@pytest.mark.parametrize("W", [2047, 2048])        # spot on a pixel centre / on a pixel edge
def test_symmetric_spot_exact_for_every_estimator(estimator, W):
    c = (W - 1) / 2
    for prof in (gauss_px(W, c, 1.2, 2000.0), tophat_px(W, c, 4.3, 0.8, 500.0)):
        d = detect_line(prof + 7.0 - 0.004 * np.arange(W), estimator=estimator)
        assert len(d) == 1
        assert abs(d["u_px"][0] - c) < 1e-9


@pytest.mark.parametrize("estimator", ["centroid", "parabola"])
def test_pixel_locking_bias_is_small(estimator):
    # the documented bound (docs/detection.md) for a pixel-integrated Gaussian, sigma >= 1 px
    W = 256
    errs = []
    for phase in np.linspace(0, 1, 21):
        c = 128 + phase
        d = detect_line(gauss_px(W, c, 1.0, 1000.0), estimator=estimator)
        errs.append(d["u_px"][0] - c)
    assert max(abs(e) for e in errs) < (2e-3 if estimator == "centroid" else 2e-2)


def test_lit_arc_centroid_is_offset_by_the_eccentricity_formula():
    beta = math.radians(30)
    W, c, R = 200, 100.3, 5.0
    _, moment = lit_arc_px(W, c, R, beta, s_psf=1e-3, height=1.0, oversample=2048)
    assert abs((moment - c) / R - lit_arc_eccentricity(beta)) < 1e-3
    prof, moment = lit_arc_px(W, c, R, beta, s_psf=0.8, height=1000.0)
    d = detect_line(prof, estimator="centroid")
    assert abs(d["u_px"][0] - moment) < 2e-3
    assert (d["u_px"][0] - c) / R == pytest.approx(lit_arc_eccentricity(beta), abs=2e-3)


@pytest.mark.parametrize("betas_deg", [(4, -134), (0, 150), (30, -60)])
def test_rod_lit_by_two_lasers_is_one_spot(betas_deg):
    # (4, -134): the default rig's camera 1, laser 1 beside it, laser 2 across the field
    # lighting a sliver at the far limb; the others give two distinct humps
    W, c, R = 200, 100.2, 5.0
    prof, moment = lit_arc_px(W, c, R, tuple(map(math.radians, betas_deg)), 0.8, 1000.0)
    d = detect_line(prof, group_px=2 * R)
    assert len(d) == 1 and not d["ambiguous"][0]
    assert abs(d["u_px"][0] - moment) < 2e-3
    split = detect_line(prof)
    assert len(split) == 1 or split["ambiguous"].all()


def test_grouping_is_local_two_thin_far_rods_stay_apart():
    """Two thin far rods 11.7 px apart whose maxima face each other (9 px apart), beside a
    near rod that looks 10.4 px wide: a grouping threshold for the whole line (the largest
    diameter, capped at 0.8 x the smallest spacing: 9.4 px) takes them as one spot in the
    middle; each rod's own diameter (~7-8.5 px, ``group_px_for``) keeps them apart, and
    still takes a rod's two humps (4.5 px apart) as one. The default rig's camera 1 on a row at
    Y_w = -360 mm, where render trial 29 lost rod 7 and put rod 6 5.5 px off."""
    W = 200
    prof = (gauss_px(W, 28.2, 1.2, 500.0) + gauss_px(W, 31.2, 1.2, 650.0)      # far rod 7
            + gauss_px(W, 39.9, 1.2, 700.0) + gauss_px(W, 42.9, 1.2, 600.0)    # far rod 6
            + gauss_px(W, 150.0, 2.5, 3000.0))                                  # a near rod
    merged = detect_line(prof, group_px=9.4)
    assert len(merged) == 2 and 33 < merged["u_px"][0] < 38
    local = (np.array([29.7, 41.4, 150.0]), np.array([7.0, 7.2, 10.4]))
    apart = detect_line(prof, group_px=local)
    assert len(apart) == 3
    np.testing.assert_allclose(apart["u_px"][:2], [29.9, 41.3], atol=0.3)
    hump = gauss_px(W, 98.0, 1.0, 600.0) + gauss_px(W, 102.5, 1.0, 500.0)    # one rod, 2 lasers
    assert len(detect_line(hump, group_px=(np.array([100.0]), np.array([7.0])))) == 1
    assert len(detect_line(hump)) == 2
    # and were they taken as one, the matcher says so: the merged spot's window holds the
    # other rod's predicted centre, so the rod it is matched to is ambiguous (dropped), not
    # silently 5 px off
    m = match_rods(merged, 3, predicted_u_px=np.array([29.7, 41.4, 150.0]))
    assert m["ambiguous"][m["found"] & (m["rod"] < 2)].all()
    assert not m["ambiguous"][2]
    # the threshold group_px_for predicts there, against the old single value
    from calib.model import camera_coords
    from calib.rod_matching import group_px_for
    cam = TABLE1[0]
    X, Y = -200.0 + 100.0 * np.arange(8), np.full(8, -360.0)       # translation 5
    gu, gv = group_px_for(cam, X, Y, 10.0)
    u = project(cam, X, Y)
    old = min(float((cam.alpha_px * 10.0 / camera_coords(cam, X, Y)[1]).max()),
              0.8 * float(np.diff(np.sort(u)).min()))
    far = np.interp(0.5 * (gu[0] + gu[1]), gu, gv)          # between rods 7 and 6
    assert far < 9.0 < old, (far, old)         # 9 px: the two maxima of trial 29


# -- noisy: unbiased, spread as predicted -----------------------------------------------------

SHAPES = {
    "gaussian": lambda W, c: (gauss_px(W, c, 1.5, 6000.0), c),
    "tophat": lambda W, c: (tophat_px(W, c, 3.5, 0.8, 900.0), c),
    "lit_arc": lambda W, c: lit_arc_px(W, c, 5.0, math.radians(35), 0.8, 900.0),
}
# the fits assume a peaked, symmetric spot: the Gaussian fit is tried on the two symmetric
# shapes, the 3-point parabola only on the Gaussian (on a flat top it is not linearisable)
CASES = [("gaussian", "centroid"), ("gaussian", "gaussian"), ("gaussian", "parabola"),
         ("tophat", "centroid"), ("tophat", "gaussian"), ("lit_arc", "centroid")]


@pytest.mark.parametrize("rows", [pytest.param(300, marks=pytest.mark.slow), 1])
@pytest.mark.parametrize(("shape", "estimator"), CASES)
def test_noisy_estimators_unbiased_with_predicted_spread(shape, estimator, rows, rng):
    """Error = deterministic pixel-locking part (noise-free, same phase) + noise part.

    Over uniform random phases the total error has zero mean; the noise part's spread
    matches linear propagation of the Poisson + read noise through the estimator.
    """
    W, n, bg_e, read_e = 256, 150, 40.0, 6.0
    ramp = bg_e + 0.05 * np.arange(W)
    gain = 1.0 if rows > 1 else 8.0                  # brighter single rows keep SNR ~ 30
    errs, noise_errs, preds = [], [], []
    for _ in range(n):
        spot, truth = SHAPES[shape](W, 128 + rng.uniform(-0.5, 0.5))
        mean_e = ramp + gain * spot
        d = detect_line(noisy_profile(mean_e, rows, read_e, rng), estimator=estimator)
        clean = detect_line(mean_e, estimator=estimator)
        assert len(d) == 1
        errs.append(d["u_px"][0] - truth)
        noise_errs.append(d["u_px"][0] - clean["u_px"][0])
        if len(preds) < 10:                           # propagate through the nominal window
            a, b = clean["window_lo"][0], clean["window_hi"][0]
            var = (mean_e[a:b + 1] + read_e**2) / rows
            preds.append(predicted_std(mean_e[a:b + 1] - ramp[a:b + 1], np.arange(a, b + 1),
                                       estimator, var)[1])
    errs, noise_errs = np.asarray(errs), np.asarray(noise_errs)
    assert abs(errs.mean()) < 3 * errs.std(ddof=1) / math.sqrt(n)
    std, pred = noise_errs.std(ddof=1), float(np.mean(preds))
    # sampling error of a std from n trials is 1/sqrt(2n); 10 % allows for the noise of the
    # background estimate and of the window bounds, which the propagation leaves out
    tol = 3 / math.sqrt(2 * n) + 0.10
    assert 1 - tol < std / pred < 1 + tol, (std, pred)


# -- flags ---------------------------------------------------------------------------------


def test_saturated_peak_flagged(rng):
    W = 600
    mean_e = 30 + gauss_px(W, 150.3, 1.5, 3000.0) + gauss_px(W, 400.7, 1.5, 40000.0)
    img = np.clip(noisy_image(mean_e, 50, 3.0, rng), 0, 4095)
    d = detect_line(img, saturation_level=4095)
    assert list(d["saturated"]) == [False, True]
    assert detect_line(img)["saturated"].sum() == 0    # no level given: nothing flagged


def test_merged_spots_flagged_ambiguous():
    W = 800
    base = gauss_px(W, 100.2, 1.5, 3000.0) + gauss_px(W, 300.6, 1.5, 3000.0)
    two_maxima = base + gauss_px(W, 500.0, 1.5, 3000.0) + gauss_px(W, 504.4, 1.5, 3000.0)
    d = detect_line(two_maxima + 10)
    assert d["ambiguous"].tolist() == [False, False, True, True]
    one_maximum = base + gauss_px(W, 500.0, 1.5, 3000.0) + gauss_px(W, 503.2, 1.5, 3000.0)
    d = detect_line(one_maximum + 10)
    assert len(d) == 3 and d["ambiguous"].tolist() == [False, False, True]
    assert "wide" in d["note"][2]


def test_spot_at_the_edge_flagged():
    d = detect_line(gauss_px(300, 1.0, 1.5, 1000.0) + gauss_px(300, 150.0, 1.5, 1000.0))
    assert d["ambiguous"].tolist() == [True, False] and d["note"][0] == "edge"


def test_flat_line_has_no_peaks(rng):
    d = detect_line(rng.normal(100, 2, (300, 2048)))
    assert len(d) == 0


# -- matching --------------------------------------------------------------------------------


def table1_prediction(cam_index=0, y=0.0):
    X = np.arange(8) * 100.0 - 350.0
    return project(TABLE1[cam_index], X, np.full(8, y))


@pytest.mark.parametrize("missing", [[3], [0], [7], [2, 5], []])
def test_missing_rods_identified_from_predictions(missing, rng):
    pred = table1_prediction(0)                       # camera 1: u decreases with rod index
    shift = 1.7                                       # a nominal model a little off
    true_u = pred + shift + rng.normal(0, 0.3, 8)
    keep = [r for r in range(8) if r not in missing]
    res = detect_image(rod_image(true_u[keep], rng=rng), 8, predicted_u_px=pred)
    assert res["found"].tolist() == [r in keep for r in range(8)]
    assert (res.loc[missing, "reason"] == "not_found").all()
    np.testing.assert_allclose(res.loc[keep, "u_px"], true_u[keep], atol=0.1)
    assert res.attrs["extra_peaks"] == 0


def test_outside_field_and_extra_peak(rng):
    pred = table1_prediction(1)
    pred[7] = 2300.0                                  # beyond the sensor
    u = list(pred[:7]) + [1700.0]                     # a stray reflection instead
    res = detect_image(rod_image(u, rng=rng), 8, predicted_u_px=pred)
    assert res["found"].tolist() == [True] * 7 + [False]
    assert res["reason"][7] == "outside_field"
    assert res.attrs["extra_peaks"] == 1


def test_orientation_without_predictions():
    u = np.sort(table1_prediction(0))
    peaks = detect_line(rod_image(u))
    fwd = match_rods(peaks, 8, orientation=+1)
    rev = match_rods(peaks, 8, orientation=-1)
    np.testing.assert_allclose(fwd["u_px"], u, atol=1e-3)
    np.testing.assert_allclose(rev["u_px"], u[::-1], atol=1e-3)
    few = match_rods(peaks.iloc[1:], 8)
    assert not few["found"].any() and (few["reason"] == "unidentified").all()
    more = match_rods(detect_line(rod_image(u) + gauss_px(2048, 1900.0, 1.6, 800.0)), 8)
    np.testing.assert_allclose(more["u_px"], u, atol=1e-3)


def test_merged_rods_with_predictions_flagged():
    pred = table1_prediction(1)
    pred[4] = pred[3] + 3.0                           # two rods nearly in line
    res = detect_image(rod_image(np.delete(pred, 4)), 8, predicted_u_px=pred)
    assert res["found"].sum() == 7
    assert res.loc[res["found"] & (res["rod"].isin([3, 4])), "ambiguous"].all()


@given(st.sets(st.integers(0, 7), max_size=4), st.floats(-8, 8), st.booleans())
def test_alignment_finds_any_missing_subset(missing, shift, flip):
    pred = table1_prediction(0)[::-1] if flip else table1_prediction(0)
    keep = [r for r in range(8) if r not in missing]
    peaks = pd.DataFrame({"u_px": pred[keep] + shift, "amplitude": 1.0, "width_px": 3.0,
                          "prominence": 1.0, "saturated": False, "ambiguous": False})
    res = match_rods(peaks, 8, predicted_u_px=pred)
    assert res["found"].tolist() == [r in keep for r in range(8)]


def test_occlusion_geometry():
    cam = TABLE1[0]
    C = cam.center_w_mm
    far = C + 2.0 * (np.array([0.0, 0.0]) - C)        # behind the origin, on the same ray
    X = np.array([0.0, far[0], 300.0])
    Y = np.array([0.0, far[1], 0.0])
    assert occluded_rods(cam, X, Y, 10.0).tolist() == [False, True, False]


# -- reading images --------------------------------------------------------------------------


@pytest.mark.parametrize("ext", ["png", "tif"])
@pytest.mark.parametrize(("dtype", "rows", "W"), [(np.uint8, 1, 2048), (np.uint16, 300, 2048),
                                                   (np.uint16, 1, 777), (np.uint8, 300, 4096)])
def test_image_round_trip_and_detection(ext, dtype, rows, W, tmp_path, rng):
    top = np.iinfo(dtype).max
    u = [W * 0.25 + 0.37, W * 0.5 - 0.21, W * 0.75 + 0.05]
    mean_e = 0.02 * top + sum(gauss_px(W, c, 1.5, 0.4 * top * 3.76) for c in u)
    img = np.clip(np.rint(noisy_image(mean_e, rows, 0.003 * top, rng)), 0, top).astype(dtype)
    path = tmp_path / f"line.{ext}"
    assert cv2.imwrite(str(path), img)
    li = load_line_image(path)
    assert li.bit_depth == (8 if dtype == np.uint8 else 16)
    assert li.saturation_level == top
    np.testing.assert_array_equal(read_line_image(path), img.astype(float))
    res = detect_image(path, 3)
    tol = 0.05 if rows > 1 else 0.25                   # 1 row of 8 bits is coarse
    np.testing.assert_allclose(res["u_px"], u, atol=tol)


def test_colour_image_converted_to_luma(tmp_path):
    W = 500
    g = np.rint(20 + gauss_px(W, 250.4, 1.5, 500.0)).astype(np.uint8)
    bgr = np.stack([g // 2, g, g], axis=-1)[None].repeat(5, axis=0)
    path = tmp_path / "colour.png"
    cv2.imwrite(str(path), bgr)
    px = read_line_image(path)
    np.testing.assert_allclose(px, bgr.astype(float) @ [0.114, 0.587, 0.299])
    assert abs(detect_line(px)["u_px"][0] - 250.4) < 0.1


def test_twelve_bit_saturation_level_override(tmp_path):
    img = np.full((4, 100), 100, np.uint16)
    img[:, 50:53] = 4095
    path = tmp_path / "s.png"
    cv2.imwrite(str(path), img)
    assert not detect_image(path, 1)["saturated"][0]
    assert detect_image(path, 1, saturation_level=4095)["saturated"][0]


def _valid_png(tmp_path):
    path = tmp_path / "ok.png"
    cv2.imwrite(str(path), (np.random.default_rng(0).random((300, 2048)) * 60000).astype(np.uint16))
    return path.read_bytes()


@pytest.mark.parametrize("kind", ["corrupt", "truncated", "empty", "text", "missing", "float"])
def test_bad_image_files(kind, tmp_path):
    path = tmp_path / f"bad_{kind}.png"
    if kind == "corrupt":
        data = bytearray(_valid_png(tmp_path))
        data[60:4000] = bytes(3940)
        path.write_bytes(bytes(data))
    elif kind == "truncated":
        path.write_bytes(_valid_png(tmp_path)[:5000])
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "text":
        path.write_text("camera,u\n1,2\n")
    elif kind == "float":
        path = tmp_path / "bad_float.tif"
        cv2.imwrite(str(path), np.ones((3, 50), np.float32))
    with pytest.raises(ImageError, match=path.name) as exc:
        read_line_image(path)
    assert "\n" not in str(exc.value)


# -- directories ------------------------------------------------------------------------------


def test_detect_directory_recovers_rods(tmp_path):
    truth = make_dir(tmp_path / "d", drop={(1, 1, 2), (2, 0, 7)})
    obs, report = detect_directory(tmp_path / "d")
    assert list(obs.columns) == ["camera", "translation", "rod", "X_w", "Y_w", "u"]
    m = obs.merge(truth, on=["camera", "translation", "rod"], validate="1:1")
    assert len(m) == len(truth) == 2 * 3 * 8 - 2
    assert np.abs(m["u"] - m["u_true"]).max() < 0.05
    miss = report[report["problem"] == "missing"]
    assert sorted(zip(miss["camera"], miss["translation"], miss["rod"])) == [(1, 1, 2), (2, 0, 7)]


def test_detect_directory_orientation_without_rig(tmp_path):
    make_dir(tmp_path / "d", rig=False, n_translations=2, ext="tif")
    with pytest.raises(InputError, match="orientation"):
        detect_directory(tmp_path / "d")
    obs, _ = detect_directory(tmp_path / "d", orientation={1: -1, 2: +1})
    with_rig_dir = tmp_path / "r"
    make_dir(with_rig_dir, n_translations=2)
    ref, _ = detect_directory(with_rig_dir)
    np.testing.assert_allclose(obs["u"], ref["u"], atol=0.05)
    assert (obs["rod"].to_numpy() == ref["rod"].to_numpy()).all()


@pytest.mark.parametrize("defect", ["no_dir", "no_targets", "bad_column", "non_numeric",
                                    "missing_image", "corrupt_image", "stray_image", "no_images"])
def test_detect_directory_bad_input(defect, tmp_path):
    d = tmp_path / "d"
    if defect != "no_dir":
        make_dir(d, n_translations=2)
    if defect == "no_targets":
        (d / "targets.csv").unlink()
    elif defect == "bad_column":
        (d / "targets.csv").write_text("translation,rod,X,Y_w\n0,0,1,2\n")
    elif defect == "non_numeric":
        t = read_targets(d / "targets.csv")
        t["X_w"] = t["X_w"].astype(object)
        t.loc[3, "X_w"] = "abc"
        t.to_csv(d / "targets.csv", index=False)
    elif defect == "missing_image":
        (d / "cam2_t01.png").unlink()
    elif defect == "corrupt_image":
        (d / "cam1_t00.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    elif defect == "stray_image":
        (d / "cam1_t05.png").write_bytes((d / "cam1_t00.png").read_bytes())
    elif defect == "no_images":
        for f in d.glob("*.png"):
            f.unlink()
    with pytest.raises(LinescanError) as exc:
        detect_directory(d)
    assert "\n" not in str(exc.value)


# -- one detection path ------------------------------------------------------------------------


def test_experiments_and_linescan_detect_give_identical_u():
    """experiments.rendered (in memory) and detect_directory (``linescan detect``) run the
    same per-image function: on the committed regression images they give the same u,
    bit for bit, rod for rod (group_px, occlusions and the saturation level included)."""
    from calib.rig import load_rig
    from experiments.rendered import detect_u
    from tests.regression.dataset import DATA

    d = DATA / "calib_wang2022"
    rig = load_rig(overrides={"sensor.rows": 16})
    obs, _ = detect_directory(d)
    targets = read_targets(d / "targets.csv")
    n_compared = 0
    for cam in rig.cameras:
        for t, g in targets.groupby("translation"):
            g = g.sort_values("rod")
            img = cv2.imread(str(d / f"cam{cam.id}_t{int(t):02d}.png"), cv2.IMREAD_UNCHANGED)
            u = detect_u(rig, cam, img, g["X_w"].to_numpy(), g["Y_w"].to_numpy())
            o = obs[(obs["camera"] == cam.id) & (obs["translation"] == t)].set_index("rod")
            for rod, v in zip(g["rod"], u):
                if rod in o.index:
                    assert v == o.at[rod, "u"]
                    n_compared += 1
                else:
                    assert np.isnan(v)
    assert n_compared == len(obs) > 50


# -- nothing silent: a Gaussian fit that falls back to the centroid says so ------------------


def test_gaussian_fallback_to_the_centroid_leaves_a_note():
    from calib.detect import estimate_centre_with_fallback, subtract_background

    # a narrow spot on the first pixel: its window holds 4 samples, too few for the fit
    prof = gauss_px(300, 0.2, 0.5, 1000.0) + gauss_px(300, 150.3, 1.0, 1000.0)
    d = detect_line(prof, estimator="gaussian")
    assert len(d) == 2
    edge, inner = d.iloc[0], d.iloc[1]
    assert edge["note"] == "edge;centroid_fallback"
    assert "centroid_fallback" not in inner["note"]
    x = np.arange(int(edge["window_lo"]), int(edge["window_hi"]) + 1)
    r = subtract_background(prof)[0][x]
    assert x.size < 5 and edge["u_px"] == estimate_centre(r, x, "centroid")
    assert estimate_centre_with_fallback(r, x, "gaussian") == (edge["u_px"], True)
    assert estimate_centre_with_fallback(r, x, "centroid") == (edge["u_px"], False)
    # the other estimators never fall back, so never note it
    for est in ("centroid", "parabola"):
        assert not detect_line(prof, estimator=est)["note"].str.contains("fallback").any()


def test_gaussian_fallback_is_reported_by_detect_directory(tmp_path, monkeypatch):
    import calib.centre_estimators

    make_dir(tmp_path / "d", n_translations=2)
    fitted, fit_report = detect_directory(tmp_path / "d", estimator="gaussian")
    assert not (fit_report["problem"] == "fallback").any()

    def fail(*args, **kw):
        raise np.linalg.LinAlgError("singular")

    monkeypatch.setattr(calib.centre_estimators, "least_squares_lm", fail)
    obs, report = detect_directory(tmp_path / "d", estimator="gaussian")
    centroid, _ = detect_directory(tmp_path / "d", estimator="centroid")
    fb = report[report["problem"] == "fallback"]
    assert len(obs) == len(fitted) and len(fb) == len(obs)       # kept, and each one said
    assert fb["detail"].str.contains("centroid used").all()
    np.testing.assert_array_equal(obs["u"], centroid["u"])
