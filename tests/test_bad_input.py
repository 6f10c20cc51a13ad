"""Bad input through the API: the specific exception and its message; the CLI's exit 2."""

import numpy as np
import pandas as pd
import pytest

import calib.refine
from calib import calibrate, save_model, synthetic
from calib.cli import main
from calib.errors import (
    ConvergenceError,
    DegenerateDataError,
    DistortionNotInvertibleError,
    InputError,
    MeasurementError,
)
from calib.model import TABLE1


def good_obs(n=7):
    return synthetic.observe(TABLE1, synthetic.target_points(n))


def _edit(fn):
    def make():
        df = good_obs()
        out = fn(df)
        return df if out is None else out
    return make


def _set(df, row, col, value):
    df[col] = df[col].astype(object)
    df.loc[row, col] = value


CASES = {
    "missing column": (_edit(lambda d: d.drop(columns="u")), InputError, "lack column(s) u"),
    "misnamed column": (_edit(lambda d: d.rename(columns={"X_w": "x_w"})), InputError,
                        "did you mean 'x_w' for 'X_w'"),
    "non-numeric": (_edit(lambda d: _set(d, 3, "u", "abc")), InputError,
                    "column 'u' is not numeric at row 3"),
    "NaN": (_edit(lambda d: d.__setitem__("Y_w", d.Y_w.where(d.index != 5, np.nan))),
            InputError, "column 'Y_w' has a non-finite value (nan) at row 5"),
    "inf": (_edit(lambda d: d.__setitem__("X_w", d.X_w.where(d.index != 7, np.inf))),
            InputError, "column 'X_w' has a non-finite value (inf) at row 7"),
    "camera id 3": (_edit(lambda d: d.__setitem__("camera", d.camera.where(d.index != 2, 3))),
                    InputError, "camera id must be 1 or 2, got 3 at row 2"),
    "camera id 0": (_edit(lambda d: d.__setitem__("camera", d.camera - 1)), InputError,
                    "camera id must be 1 or 2, got 0"),
    "one camera missing": (_edit(lambda d: d[d.camera == 1]), InputError,
                           "no observations for camera 2"),
    "too few points": (_edit(lambda d: d.groupby("camera").head(7)), DegenerateDataError,
                       "7 points, fewer than its 8 parameters"),
    "single translation": (lambda: good_obs(1), DegenerateDataError, "collinear"),
    "constant u": (_edit(lambda d: d.__setitem__("u", d.u.where(d.camera == 1, 900.0))),
                   DegenerateDataError, "camera 2: all u are equal"),
    "duplicated points": (_edit(lambda d: pd.concat([d, d.iloc[[4]]], ignore_index=True)),
                          DegenerateDataError, "duplicated point"),
    "u off the sensor": (_edit(lambda d: d.__setitem__("u", d.u * 3)), InputError,
                         "off the sensor"),
    "empty": (lambda: good_obs().iloc[:0], InputError, "empty"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_api_bad_observations(name):
    make, exc, fragment = CASES[name]
    with pytest.raises(exc) as info:
        calibrate(make())
    assert fragment in str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("name", list(CASES))
def test_cli_bad_observations(name, tmp_path, capsys):
    make, _, fragment = CASES[name]
    obs = tmp_path / "obs.csv"
    make().to_csv(obs, index=False)
    out = tmp_path / "model.json"
    assert main(["calibrate", str(obs), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("linescan calibrate: error: ")
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["obs.csv"]


def test_cli_reports_csv_line_numbers(tmp_path, capsys):
    df = good_obs()
    _set(df, 3, "u", "abc")
    obs = tmp_path / "obs.csv"
    df.to_csv(obs, index=False)
    assert main(["calibrate", str(obs), "--out", str(tmp_path / "m.json")]) == 2
    assert "obs.csv line 5" in capsys.readouterr().err


def test_cli_malformed_and_missing_csv(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text('camera,X_w,Y_w,u\n1,2,3,4\n1,2,"3\n')
    assert main(["calibrate", str(bad), "--out", str(tmp_path / "m.json")]) == 2
    assert "malformed CSV" in capsys.readouterr().err
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    assert main(["calibrate", str(empty), "--out", str(tmp_path / "m.json")]) == 2
    assert "empty" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path / "nope.csv"), "--out", str(tmp_path / "m.json")]) == 2
    assert "No such file" in capsys.readouterr().err
    assert not (tmp_path / "m.json").exists()


def test_fit_that_does_not_converge(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(calib.refine, "MAX_NFEV", 2)
    with pytest.raises(ConvergenceError, match="did not converge"):
        calibrate(good_obs())
    obs = tmp_path / "obs.csv"
    good_obs().to_csv(obs, index=False)
    assert main(["calibrate", str(obs), "--out", str(tmp_path / "m.json")]) == 2
    assert "did not converge" in capsys.readouterr().err
    assert not (tmp_path / "m.json").exists()


def test_distortion_that_cannot_be_inverted(tmp_path, capsys):
    # k1 = -3 folds Eq. 7 at |x| = 1/3, inside the calibration points' range of camera 1
    rig = (TABLE1[0].replace(k1=-3.0, k2=0.0), TABLE1[1])
    df = synthetic.observe(rig, synthetic.target_points())
    with pytest.raises(DistortionNotInvertibleError, match="camera 1"):
        calibrate(df)
    obs = tmp_path / "obs.csv"
    df.to_csv(obs, index=False)
    assert main(["calibrate", str(obs), "--out", str(tmp_path / "m.json")]) == 2
    assert "not invertible" in capsys.readouterr().err


@pytest.fixture
def model_file(tmp_path):
    p = tmp_path / "model.json"
    save_model(calibrate(good_obs()), p)
    return p


@pytest.mark.parametrize("u1, u2, fragment", [
    ([1000.0, np.nan], [1000.0, 1000.0], "NaN"),
    ([1000.0, 5000.0], [1000.0, 1000.0], "sensor"),
])
def test_measure_bad_pairs(model_file, tmp_path, capsys, u1, u2, fragment):
    from calib import load_model
    model = load_model(model_file)
    with pytest.raises(MeasurementError):
        model.measure(u1, u2)
    X, Y = model.measure(u1, u2, on_invalid="nan")
    assert np.isfinite(X[0]) and np.isnan(X[1]) and np.isnan(Y[1])
    pairs = tmp_path / "pairs.csv"
    pd.DataFrame({"u1": u1, "u2": u2}).to_csv(pairs, index=False)
    out = tmp_path / "points.csv"
    assert main(["measure", str(model_file), str(pairs), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("linescan measure: error: ") and err.count("\n") == 1
    assert not out.exists()
    # with --invalid nan the row is kept, NaN there, finite elsewhere
    assert main(["measure", str(model_file), str(pairs), "--out", str(out),
                 "--invalid", "nan"]) == 0
    got = pd.read_csv(out)
    assert np.isnan(got.X_w[1]) and np.isfinite(got.sigma_X[0])


def test_measure_bad_pairs_file(model_file, tmp_path, capsys):
    pairs = tmp_path / "pairs.csv"
    pairs.write_text("u1,v2\n1000,1000\n")
    assert main(["measure", str(model_file), str(pairs), "--out", str(tmp_path / "o.csv")]) == 2
    assert "missing column(s) u2" in capsys.readouterr().err
    pairs.write_text("u1,u2\n1000,abc\n")
    assert main(["measure", str(model_file), str(pairs), "--out", str(tmp_path / "o.csv")]) == 2
    assert "line 2: column 'u2' is not numeric" in capsys.readouterr().err


def test_measure_bad_model_file(tmp_path, capsys):
    m = tmp_path / "m.json"
    m.write_text('{"format": {"name": "linescan-stereo-model", "version": 9}}')
    pairs = tmp_path / "pairs.csv"
    pairs.write_text("u1,u2\n1000,1000\n")
    assert main(["measure", str(m), str(pairs), "--out", str(tmp_path / "o.csv")]) == 2
    assert "version is 9, expected 1" in capsys.readouterr().err


def test_bad_arguments():
    with pytest.raises(InputError, match="unknown method"):
        calibrate(good_obs(), method="zhang")
    with pytest.raises(InputError, match="DataFrame"):
        calibrate([[1, 2, 3, 4]])
    with pytest.raises(InputError, match="sigma_px"):
        calibrate(good_obs(), sigma_px=-1.0)
