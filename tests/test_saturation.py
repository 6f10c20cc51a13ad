"""The clipping level from the sensor's physics (calib.saturation) and detect's flags."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pandas as pd

from calib.cli import main
from calib.cli_detect import summarise
from calib.rig import load_rig
from calib.saturation import clip_level_dn, manifest_clip_level
from sim.noise import apply_sensor, saturation_dn
from tests.helpers import make_dir

SENSOR = load_rig().sensor


def test_default_sensor_clips_at_its_full_well_below_the_adc_top():
    # scenes/default.toml: 64 DN + 0.13 DN/e- x (30000 e- - 3 x 20 e-)
    assert clip_level_dn(SENSOR) == 64 + 0.13 * (30000 - 60)
    assert clip_level_dn(SENSOR) < SENSOR.max_dn == 4095
    ten_bit = dataclasses.replace(SENSOR, bit_depth=10)
    assert clip_level_dn(ten_bit) == 1023                 # the ADC top is the lower one


def test_level_catches_the_sensor_models_full_pixels_and_spares_unsaturated_ones():
    rng = np.random.default_rng(3)
    s = dataclasses.replace(SENSOR, rows=2000)
    full = apply_sensor(np.full(50, 100.0), s, rng)       # λ = 3.5e6 e- >> full well
    assert abs(full.mean() - saturation_dn(s)) < 0.5
    below = np.mean(full < clip_level_dn(s))
    assert below < 0.003                                  # 3 sigma one-sided tail: 0.00135
    lam = 0.97 * s.full_well_e                            # 3 % below the well: not clipped
    near = apply_sensor(np.full(50, lam / s.exposure), s, rng)
    assert not (near >= clip_level_dn(s)).any()


def _manifest(folder, sensor: dict | None) -> None:
    doc = {"generator": "linescan render"}
    if sensor is not None:
        doc["rig"] = {"sensor": sensor}
    (folder / "manifest.json").write_text(json.dumps(doc))


def test_manifest_level_names_its_source(tmp_path):
    assert manifest_clip_level(tmp_path) is None          # no manifest: no level
    _manifest(tmp_path, load_rig().to_dict()["sensor"])
    level, why = manifest_clip_level(tmp_path)
    assert level == clip_level_dn(SENSOR) and "full well" in why and "manifest.json" in why


def test_detect_flags_rods_clipped_at_the_full_well(tmp_path, capsys):
    """Rods clipped at ~3964 DN (full well), below 4095: each one is flagged saturated."""
    d = tmp_path / "d"
    make_dir(d, n_translations=2)
    _manifest(d, load_rig().to_dict()["sensor"])
    img = cv2.imread(str(d / "cam1_t00.png"), cv2.IMREAD_UNCHANGED).astype(float)
    rng = np.random.default_rng(1)
    top = saturation_dn(SENSOR)                           # 3964 DN: the full well's mean code
    img = np.minimum(img * 2.5, top) + rng.normal(0, 2.6, img.shape)
    cv2.imwrite(str(d / "cam1_t00.png"), np.clip(np.rint(img), 0, 4095).astype(np.uint16))
    assert img.max() < 4095
    rep = tmp_path / "rep.csv"
    assert main(["detect", str(d), "--out", str(tmp_path / "obs.csv"), "--report", str(rep)]) == 0
    out = capsys.readouterr().out
    assert "clipping level 3956.2 DN (full well" in out
    r = pd.read_csv(rep)
    sat = r[r["problem"] == "saturated"]
    assert set(zip(sat["camera"], sat["translation"])) == {(1, 0)} and len(sat) == 8
    assert "camera 1: 2 image(s) with rods, 8 rod centre(s) kept; 0 missing, 8 saturated" in out
    assert all(f"cam1_t00.png rod {k}: saturated" in out for k in range(8))
    obs = pd.read_csv(tmp_path / "obs.csv")
    assert not ((obs["camera"] == 1) & (obs["translation"] == 0)).any()   # clipped rods left out


def test_every_saturated_rod_is_listed_beyond_the_line_limit():
    rep = pd.DataFrame([(1, t, r, f"cam1_t{t:02d}.png", p, "x") for t in range(3)
                        for r in range(8) for p in ("missing", "saturated")],
                       columns=["camera", "translation", "rod", "image", "problem", "detail"])
    obs = pd.DataFrame(columns=["camera", "translation", "rod", "X_w", "Y_w", "u"])
    text = summarise(obs, rep, max_lines=5)
    assert text.count(": saturated (") == 24 and text.count(": missing (") == 5
    assert "... 19 more problem(s)" in text
