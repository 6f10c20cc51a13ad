"""The bias model's and the corrected calibration's outputs, as the reference the fast paths
are tested against (``tests/test_bias_speed.py``).

``cases()`` lists the configurations: the default rig's 8-rod target placements, lone rods
across the field, and glossy finishes (metal, plastic at GGX 0.2 and 0.4); ``compute()``
evaluates them with the current code. ``tests/data/bias_reference.npz`` holds what
``compute()`` gave *before* the batched and warm-started paths were written (commit of
branch ``biasspeed``'s first change), except the ``corrected/wang2022p`` entries: those
were saved again when the merge brought ``placementvce``'s change to wang2022p's
σ-estimating passes (one loose pass, then full fits; a change of ~1e-7 relative, not of the
bias loop), with the bias loop as batched and every other entry unchanged; and three glossy
entries (``metal0.2/img0/cam1``, ``plastic0.2/img0/cam1``, ``plastic0.2/img0/cam2``), each one
rod's ``ambiguous`` flag, saved again when the model's detector learned to compare its spots'
windows with the predictions in sensor pixels, not in the cropped line's index
(``tests/test_rod_bias.py``, the crop test). Regenerate it only on purpose:

    .venv/bin/python -m tests.bias_reference
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

REFERENCE = Path(__file__).with_name("data") / "bias_reference.npz"
ROUGH = (("metal", 0.2), ("metal", 0.4), ("plastic", 0.2), ("plastic", 0.4))


def illuminations():
    """``{name: Illumination}``: the default (matte) rig and the glossy finishes of ROUGH."""
    from calib.lasers import illumination_from_rig, read_illumination
    from calib.rig import load_rig
    from scenes import __file__ as scenes_init

    out = {"matte": read_illumination(scenes_init.replace("__init__.py", "default.toml"))}
    for kind, a in ROUGH:
        over = {"rod_eta": [2.9] * 3, "rod_k": [3.0] * 3} if kind == "metal" else {}
        out[f"{kind}{a}"] = illumination_from_rig(load_rig(overrides={"target": {
            "rod_surface": kind, "rod_roughness": a, **over}}))
    return out


def images():
    """``[(X_w (M,), Y_w (M,))]``: each placement of the 8-rod target, and 15 lone rods."""
    from calib import synthetic
    from calib.baselines.ma2014 import special_locations

    tp = synthetic.target_points()
    out = [(g["X_w"].to_numpy(float), g["Y_w"].to_numpy(float))
           for _, g in tp.groupby("translation", sort=True)]
    loc = special_locations()
    out += [(np.array([x]), np.array([y])) for x, y in loc[["X_w", "Y_w"]].to_numpy(float)]
    return out


def scattered_rows(ims, seed: int, count: int):
    """``ims`` (a list of (X, Y) images, mm) plus ``count`` random rows of 1-9 rods (spacings
    8-60 mm with scatter: close, merged, occluded and off-sensor rods), from ``seed``; then
    the stacked ``X, Y`` (mm) and each rod's image ``label``, for ``predict_images``."""
    rng = np.random.default_rng(seed)
    ims = list(ims)
    for _ in range(count):
        n = int(rng.integers(1, 10))
        x0, y0, ang = rng.uniform(-500, 500), rng.uniform(-400, 400), rng.uniform(0, np.pi)
        s = np.arange(n) * rng.uniform(8, 60) + rng.normal(0, rng.uniform(0, 10), n)
        ims.append((x0 + s * np.cos(ang), y0 + s * np.sin(ang)))
    X = np.concatenate([x for x, _ in ims])
    Y = np.concatenate([y for _, y in ims])
    return X, Y, np.repeat(np.arange(len(ims)), [len(x) for x, _ in ims])


def assert_switch_changes_nothing(monkeypatch, switch, X, Y, label, ill, module=None):
    """``calib.rod_bias.predict_images`` for each of Table 1's cameras with the fast path
    ``switch`` (a module flag of ``module``, default calib.rod_bias, e.g. "SPOT_KERNEL") on
    and off: every array bit for bit the same. Returns the fast path's predictions, one per
    camera."""
    import calib.rod_bias as rb
    from calib.model import TABLE1
    from calib.rod_bias import predict_images

    module = rb if module is None else module
    out = []
    for cam in TABLE1:
        fast = predict_images(cam, X, Y, label, ill)
        monkeypatch.setattr(module, switch, False)
        slow = predict_images(cam, X, Y, label, ill)
        monkeypatch.setattr(module, switch, True)
        for a, b in zip(fast, slow):
            np.testing.assert_array_equal(a, b)
        out.append(fast)
    return out


def corrected_observations(method):
    """The benchmark's biased observations of ``method``'s protocol (truth's bias added)."""
    from calib import synthetic
    from calib.bias_correction import observation_bias
    from calib.model import TABLE1
    from experiments import protocol

    ill = illuminations()["matte"]
    obs = synthetic.observe(TABLE1, protocol.calibration_points(
        "wang2022" if method == "wang2022p" else method))
    return obs.assign(u=obs["u"] + observation_bias({1: TABLE1[0], 2: TABLE1[1]}, obs, ill)), ill


def compute():
    """``{key: ndarray}`` of the current code's outputs (see the module docstring)."""
    from calib.model import TABLE1
    from calib.rod_bias import predict_image
    from calib.stereo import calibrate

    out = {}
    for name, ill in illuminations().items():
        for i, (X, Y) in enumerate(images()):
            if name != "matte" and i >= 7 + 3:      # glossy: the placements and 3 lone rods
                continue
            for cam in TABLE1:
                r = predict_image(cam, X, Y, ill)
                out[f"{name}/img{i}/cam{cam.id}"] = np.concatenate(
                    [r.u_axis_px, r.u_detected_px, r.found, r.ambiguous])
    for method in ("wang2022", "ma2014", "wang2022p"):
        obs, ill = corrected_observations(method)
        # wang2022p at the stated S = 0.5 mm the reference was saved with (its default is
        # now "auto", a second joint fit: not the batching this file pins)
        extra = {"placement_sigma_mm": 0.5} if method == "wang2022p" else {}
        m = calibrate(obs, method, correct_bias=True, rig=ill, **extra)
        bc = m.fit_info["bias_correction"]
        out[f"corrected/{method}/params"] = np.concatenate([c.to_vector() for c in m.cameras]
                                                           + [np.ravel(c) for c in m.lens_coeffs])
        out[f"corrected/{method}/cov"] = np.concatenate([np.ravel(c) for c in m.covariance])
        out[f"corrected/{method}/loop"] = np.array([bc["iterations"], bc["bias_rms_px"],
                                                    bc["bias_max_px"]] + bc["history_px"])
    return out


if __name__ == "__main__":
    np.savez_compressed(REFERENCE, **compute())
    print(f"wrote {REFERENCE}")
