"""``linescan detect`` on synthetic directories (no rendering)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from calib.cli import main
from calib.cli_detect import parse_orientation
from calib.errors import InputError
from tests.helpers import exit_status, make_dir


def test_cli_detect_writes_observations(tmp_path, capsys):
    truth = make_dir(tmp_path / "d", drop={(2, 1, 0)})
    out, rep = tmp_path / "obs.csv", tmp_path / "report.csv"
    rc = main(["detect", str(tmp_path / "d"), "--out", str(out), "--report", str(rep),
               "--estimator", "gaussian"])
    assert rc == 0
    obs = pd.read_csv(out)
    assert list(obs.columns) == ["camera", "translation", "rod", "X_w", "Y_w", "u"]
    m = obs.merge(truth, on=["camera", "translation", "rod"], validate="1:1")
    assert len(m) == len(truth) and np.abs(m["u"] - m["u_true"]).max() < 0.05
    report = pd.read_csv(rep)
    assert report[["camera", "translation", "rod", "problem"]].values.tolist() == [
        [2, 1, 0, "missing"]]
    text = capsys.readouterr().out
    assert "camera 1:" in text and "camera 2:" in text and "1 missing" in text
    assert not list(tmp_path.glob(".*.tmp"))          # no temporary file left behind


def test_cli_detect_orientation_option(tmp_path):
    make_dir(tmp_path / "d", rig=False, n_translations=2)
    out = tmp_path / "obs.csv"
    assert main(["detect", str(tmp_path / "d"), "--out", str(out),
                 "--orientation", "1:-1,2:+1"]) == 0
    assert len(pd.read_csv(out)) == 2 * 2 * 8


@pytest.mark.parametrize("case", ["no_dir", "no_targets", "no_orientation", "bad_orientation",
                                  "corrupt_image", "out_dir_missing"])
def test_cli_detect_bad_input_exit_2(case, tmp_path, capsys):
    d = tmp_path / "d"
    args = ["detect", str(d), "--out", str(tmp_path / "obs.csv")]
    if case != "no_dir":
        make_dir(d, n_translations=2, rig=case not in ("no_orientation",))
    if case == "no_targets":
        (d / "targets.csv").unlink()
    elif case == "bad_orientation":
        args += ["--orientation", "1:+2"]
    elif case == "corrupt_image":
        (d / "cam2_t00.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    elif case == "out_dir_missing":
        args[3] = str(tmp_path / "nowhere" / "obs.csv")
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("linescan detect: error: ")
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "obs.csv").exists()


def test_parse_orientation():
    assert parse_orientation("1:+1,2:-1") == {1: 1, 2: -1}
    assert parse_orientation(" 2:-1 ") == {2: -1}
    for bad in ("1", "3:+1", "1:0", "a:b"):
        with pytest.raises(InputError):
            parse_orientation(bad)


@pytest.mark.parametrize("name", ["cam1_t00.png",
                                  pytest.param("cam1_t00.tif", marks=pytest.mark.slow)])
def test_cli_truncated_image_one_line_on_real_stderr(name, tmp_path):
    # a subprocess, so that anything libpng / libtiff wrote to file descriptor 2 would show
    d = tmp_path / "d"
    make_dir(d, n_translations=2, ext=Path(name).suffix[1:])
    data = (d / name).read_bytes()
    (d / name).write_bytes(data[: len(data) // 2])
    exe = Path(sys.executable).with_name("linescan")
    res = subprocess.run([str(exe), "detect", str(d), "--out", str(tmp_path / "o.csv")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1 and name in res.stderr, res.stderr


def test_saturated_image_says_saturated(tmp_path, capsys):
    import cv2
    make_dir(tmp_path / "d", n_translations=2)
    img = cv2.imread(str(tmp_path / "d" / "cam1_t00.png"), cv2.IMREAD_UNCHANGED)
    img[:] = 65535                                       # clipped everywhere
    cv2.imwrite(str(tmp_path / "d" / "cam1_t00.png"), img)
    rep = tmp_path / "report.csv"
    assert main(["detect", str(tmp_path / "d"), "--out", str(tmp_path / "obs.csv"),
                 "--report", str(rep)]) == 0
    r = pd.read_csv(rep)
    mine = r[(r["camera"] == 1) & (r["translation"] == 0)]
    assert len(mine) == 8 and set(mine["problem"]) == {"saturated"}
    assert "clipping level 65535" in mine["detail"].iloc[0]
    assert "8 saturated" in capsys.readouterr().out
    assert "not_found" not in rep.read_text()


def test_corrupt_manifest_does_not_switch_off_the_saturation_check(tmp_path, capsys):
    make_dir(tmp_path / "d", n_translations=2)
    (tmp_path / "d" / "manifest.json").write_text('{"sensor": {"bit_depth": 12')   # truncated
    out = tmp_path / "obs.csv"
    assert exit_status(main, ["detect", str(tmp_path / "d"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "manifest.json: corrupt manifest" in err and "--saturation-level" in err
    assert len(err.strip().splitlines()) == 1 and not out.exists()
    # the user's explicit level makes the manifest unnecessary
    assert main(["detect", str(tmp_path / "d"), "--out", str(out),
                 "--saturation-level", "4095"]) == 0


def test_cli_detect_detector_option(tmp_path):
    make_dir(tmp_path / "d", n_translations=2)
    runs = {}
    for name, extra in (("default", []),
                        ("explicit", ["--detector", "min_snr=6,window_margin_px=2"]),
                        ("margin0", ["--detector", "window_margin_px=0"])):
        out = tmp_path / f"{name}.csv"
        assert main(["detect", str(tmp_path / "d"), "--out", str(out), *extra]) == 0
        runs[name] = out.read_bytes()
    assert runs["explicit"] == runs["default"]
    assert runs["margin0"] != runs["default"]
