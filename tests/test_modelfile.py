"""Model file: exact round trip, atomic writes, and every kind of bad file."""

import json
import math

import numpy as np
import pytest

from calib import calibrate, load_model, synthetic
from calib.errors import ModelFileError
from calib.model import TABLE1
from calib.modelfile import cameras_to_json, load_cameras, save_model


@pytest.fixture(scope="module")
def model():
    rng = np.random.default_rng(3)
    return calibrate(synthetic.observe(TABLE1, synthetic.target_points(), 0.43, rng))


def _floats(m):
    out = [getattr(c, f) for c in m.cameras for f in
           ("alpha_px", "u0_px", "theta_deg", "tx_mm", "tz_mm", "k0", "k1", "k2")]
    out += [*m.sigma_px, *m.rms_px]
    out += [v for C in m.covariance for v in C.ravel()]
    out += [v for c in m.lens_coeffs for v in c]
    return np.array(out)


def test_round_trip_is_bit_exact(model, tmp_path):
    p = tmp_path / "m.json"
    save_model(model, p)
    back = load_model(p)
    assert back == model
    assert _floats(back).tobytes() == _floats(model).tobytes()
    assert back.n_points == model.n_points and dict(back.fit_info) == dict(model.fit_info)
    # and again: file → model → file gives the same bytes
    q = tmp_path / "m2.json"
    save_model(back, q)
    assert q.read_bytes() == p.read_bytes()


def test_file_layout(model, tmp_path):
    p = tmp_path / "m.json"
    save_model(model, p)
    d = json.loads(p.read_text())
    assert d["format"] == {"name": "linescan-stereo-model", "version": 1}
    assert d["method"] == "wang2022"
    for c in d["cameras"]:
        for key in ("id", "alpha_px", "u0_px", "theta_deg", "tx_mm", "tz_mm", "k0", "k1", "k2",
                    "rms_px", "n_points", "width_px", "sigma_px", "covariance"):
            assert key in c
        assert c["covariance"]["order"][2] == "theta_rad"
        assert len(c["covariance"]["matrix"]) == 8


def test_arrays_are_read_only(model):
    with pytest.raises(ValueError):
        model.covariance[0][0, 0] = 1.0
    with pytest.raises(ValueError):
        model.lens_coeffs[0][2] = 1.0
    with pytest.raises(AttributeError):
        model.method = "x"


def test_cameras_only_file(tmp_path):
    p = tmp_path / "rig.json"
    cameras_to_json(TABLE1, p)
    assert load_cameras(p) == TABLE1
    m = load_model(p)
    assert m.method == "truth" and m.covariance == (None, None)
    assert all(math.isnan(v) for v in m.rms_px)


def test_failed_write_leaves_old_file(model, tmp_path, monkeypatch):
    p = tmp_path / "m.json"
    save_model(model, p)
    before = p.read_bytes()
    import calib.fileio as mf  # the writer save_model uses

    def boom(*a, **k):
        raise OSError("disk full")
    monkeypatch.setattr(mf.os, "replace", boom)
    with pytest.raises(OSError):
        save_model(model, p)
    assert p.read_bytes() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["m.json"]


def _write_variant(model, tmp_path, edit):
    p = tmp_path / "m.json"
    save_model(model, p)
    d = json.loads(p.read_text())
    edit(d)
    p.write_text(json.dumps(d))
    return p


@pytest.mark.parametrize("edit, fragment", [
    (lambda d: d["format"].update(version=2), "version is 2, expected 1"),
    (lambda d: d["format"].update(name="other"), "expected 'linescan-stereo-model'"),
    (lambda d: d.pop("format"), "missing 'format'"),
    (lambda d: d["cameras"][0].pop("alpha_px"), "missing key 'alpha_px'"),
    (lambda d: d.pop("cameras"), "missing key 'cameras'"),
    (lambda d: d["cameras"][1].update(tz_mm="far"), "tz_mm must be a finite number"),
    (lambda d: d["cameras"][1].update(tz_mm=-5.0), "tz_mm must be > 0"),
    (lambda d: d["cameras"][0]["covariance"]["matrix"].pop(), "shape (8, 8)"),
    (lambda d: d["cameras"].pop(), "ids [1, 2]"),
])
def test_bad_model_files(model, tmp_path, edit, fragment):
    with pytest.raises(ModelFileError, match=fragment.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[").replace("]", r"\]")):
        load_model(_write_variant(model, tmp_path, edit))


def test_truncated_corrupt_nonfinite(model, tmp_path):
    p = tmp_path / "m.json"
    save_model(model, p)
    text = p.read_text()
    p.write_text(text[: len(text) // 2])
    with pytest.raises(ModelFileError, match="truncated"):
        load_model(p)
    p.write_text("{not json")
    with pytest.raises(ModelFileError, match="corrupt"):
        load_model(p)
    p.write_text(text.replace('"k1": ', '"k1": NaN, "x": ', 1))
    with pytest.raises(ModelFileError, match="non-finite"):
        load_model(p)
    p.write_text("")
    with pytest.raises(ModelFileError, match="empty"):
        load_model(p)
    p.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(ModelFileError, match="not a text"):
        load_model(p)


@pytest.fixture(scope="module")
def ma_model():
    from calib.baselines import ma2014
    rng = np.random.default_rng(4)
    return calibrate(synthetic.observe(TABLE1, ma2014.special_locations(), 0.43, rng),
                     method="ma2014")


def test_ma2014_round_trip_with_covariance(ma_model, tmp_path):
    assert all(C.shape == (7, 7) for C in ma_model.covariance)
    p = tmp_path / "ma.json"
    save_model(ma_model, p)
    d = json.loads(p.read_text())
    assert d["format"]["version"] == 1
    cov = d["cameras"][0]["covariance"]
    assert cov["order"] == ["alpha_px", "u0_px", "theta_rad", "tx_mm", "tz_mm", "c2", "c3"]
    assert cov["units"] == ["px", "px", "rad", "mm", "mm", "1", "1"]
    back = load_model(p)
    assert back == ma_model and _floats(back).tobytes() == _floats(ma_model).tobytes()
    u1, u2 = np.array([1000.0, 900.0]), np.array([1000.0, 1100.0])
    assert np.array_equal(back.uncertainty(u1, u2), ma_model.uncertainty(u1, u2))
    q = tmp_path / "ma2.json"
    save_model(back, q)
    assert q.read_bytes() == p.read_bytes()


def test_ma2014_file_without_covariance_still_loads(ma_model, tmp_path):
    p = _write_variant(ma_model, tmp_path,
                       lambda d: [c.update(covariance=None) for c in d["cameras"]])
    m = load_model(p)
    assert m.covariance == (None, None) and m.lens_coeffs[0][3] == ma_model.lens_coeffs[0][3]


def _set_order(d, order):
    d["cameras"][1]["covariance"]["order"] = order


@pytest.mark.parametrize("edit, fragment", [
    (lambda d: _set_order(d, ["alpha_px", "u0_px", "theta_rad", "tx_mm", "tz_mm", "k0", "k1",
                              "k2"]), "covariance order is"),
    (lambda d: d["cameras"][1]["covariance"].pop("order"), "covariance order is None"),
    (lambda d: d["cameras"][0]["covariance"]["matrix"].pop(), "shape (7, 7)"),
    (lambda d: d["cameras"][0]["lens_coeffs"].__setitem__(4, 0.1), "do not match"),
    (lambda d: d["cameras"][0].pop("lens_coeffs"), "missing key 'lens_coeffs'"),
])
def test_bad_ma2014_files(ma_model, tmp_path, edit, fragment):
    with pytest.raises(ModelFileError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        load_model(_write_variant(ma_model, tmp_path, edit))


def test_wang2022_file_must_not_carry_ma2014_order(model, tmp_path):
    p = _write_variant(model, tmp_path, lambda d: d["cameras"][0]["covariance"].update(
        order=["alpha_px", "u0_px", "theta_rad", "tx_mm", "tz_mm", "c2", "c3"]))
    with pytest.raises(ModelFileError, match="covariance order is"):
        load_model(p)
