"""``--rig RENDER_DIR`` gives the rig as its user knows it, never the rig as built.

A render of a rig with ``[tolerances]`` keeps three rigs in its ``manifest.json``: the
nominal one (``rig``), the one its user knows (``known_rig``: design cameras, measured
lasers, rod diameter and PSF) and the draw (``as_built``). Every verb that reads a render
folder as a rig (``calibrate``/``crossval --correct-bias --rig``, ``plan --rig``,
``render``/``reproduce --rig``) and ``detect DIR`` (its rod diameter) read it through the
one reader, :func:`calib.rig_toml.read_rig_source`, and get ``known_rig``; the ``as_built``
record is never opened (poisoning it changes nothing). Without tolerances the three are
one rig, and ``--rig FILE`` and ``--rig RENDER_DIR`` give bit-identical models.
The renderer is stubbed: only the rig parts of the folder are tested.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from calib import synthetic
from calib.cli import main
from calib.errors import RigError
from calib.lasers import illumination_from_rig, read_illumination
from calib.plan_rig import read_rig
from calib.rig import load_rig
from calib.tolerances import TYPICAL
from experiments import protocol
from sim.as_built import as_built_seed, draw

SEED = 11


@pytest.fixture
def stub_renderer(monkeypatch):
    import sim.render

    def fake(rig, positions, camera_ids=(1, 2), spp=None, seed=None, **kw):
        n = positions["translation"].nunique()
        return {cid: np.zeros((n, 2048)) for cid in camera_ids}

    monkeypatch.setattr(sim.render, "render_cameras", fake)


def _render(tmp_path, rig, name="render"):
    from sim.render import render_dataset
    return render_dataset(rig, tmp_path / name, progress=False, seed=SEED)


@pytest.fixture
def typical_render(tmp_path, stub_renderer):
    """A render of the default rig with the typical tolerances, and its draw."""
    rig = load_rig(overrides={"tolerances": TYPICAL})
    out = _render(tmp_path, rig)
    return out, rig, draw(rig, as_built_seed(SEED))


@pytest.fixture(scope="module")
def obs_csv(tmp_path_factory):
    obs = synthetic.observe(load_rig().cameras, protocol.calibration_points("wang2022"))
    p = tmp_path_factory.mktemp("obs") / "obs.csv"
    obs.to_csv(p, index=False, float_format="%.17g")
    return p


def test_every_reader_of_a_render_folder_gets_the_rig_as_known(typical_render):
    out, rig, ab = typical_render
    known = illumination_from_rig(ab.known)
    assert known != illumination_from_rig(rig)          # the measured lasers, not the nominal
    assert known != illumination_from_rig(ab.rig)       # nor the lasers as built
    for src in (out, out / "manifest.json", out / "rig.json"):
        assert load_rig(src).to_dict() == ab.known.to_dict()      # render/reproduce --rig
        assert read_illumination(src) == known                    # calibrate/crossval --rig
        assert read_rig(src).illumination == known                # plan --rig
    assert load_rig(out).cameras == rig.cameras                   # the design cameras
    assert load_rig(out).tolerances == rig.tolerances             # the user's stated spec


def test_the_as_built_record_is_never_opened(typical_render):
    out, _, ab = typical_render
    man = json.loads((out / "manifest.json").read_text())
    assert "as_known_rig" not in man["as_built"]        # one home: the top-level known_rig
    man["as_built"] = {"as_built_rig": "poison", "positions": None}
    (out / "manifest.json").write_text(json.dumps(man))
    assert read_illumination(out) == illumination_from_rig(ab.known)
    del man["as_built"]
    (out / "manifest.json").write_text(json.dumps(man))
    assert load_rig(out).to_dict() == ab.known.to_dict()


def test_a_manifest_whose_known_rig_is_not_a_table_is_refused(typical_render):
    out, _, _ = typical_render
    man = json.loads((out / "manifest.json").read_text())
    man["known_rig"] = [1, 2]
    (out / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(RigError, match="known_rig must be a rig table"):
        load_rig(out)


def test_zero_tolerances_file_and_render_folder_give_bit_identical_models(
        tmp_path, stub_renderer, obs_csv, capsys):
    path = tmp_path / "rig.toml"
    path.write_text("[[lasers]]\nid = 1\nposition_mm = [-1300.0, -520.0, 0.0]\n"
                    "[target]\nrod_diameter_mm = 9.0\n")
    out = _render(tmp_path, load_rig(path))
    man = json.loads((out / "manifest.json").read_text())
    assert man["known_rig"] == man["rig"] == load_rig(path).to_dict()
    models = []
    for i, rig_arg in enumerate((path, out, out / "rig.json")):
        m = tmp_path / f"model{i}.json"
        assert main(["calibrate", str(obs_csv), "--correct-bias", "--rig", str(rig_arg),
                     "--out", str(m)]) == 0, capsys.readouterr().err
        models.append(m.read_bytes())
    assert models[0] == models[1] == models[2]


def test_calibrate_from_a_render_folder_is_told_the_measured_lasers(
        typical_render, obs_csv, tmp_path, monkeypatch, capsys):
    """The CLI path: what reaches calib.stereo.calibrate is the rig as known, and no laser
    position, diameter or PSF of the rig as built is anywhere in it."""
    import calib.stereo

    out, rig, ab = typical_render
    seen = []
    real = calib.stereo.calibrate

    def spy(obs, **kw):
        seen.append(kw)
        return real(obs, **kw)

    monkeypatch.setattr(calib.stereo, "calibrate", spy)
    model = tmp_path / "m.json"
    assert main(["calibrate", str(obs_csv), "--correct-bias", "--rig", str(out),
                 "--out", str(model)]) == 0, capsys.readouterr().err
    told = [kw["rig"] for kw in seen if kw.get("correct_bias")]
    assert told and all(t == illumination_from_rig(ab.known) for t in told)
    built = {la.position_mm for la in ab.rig.lasers}
    for t in told:
        assert not {la.position_mm for la in t.lasers} & built
        assert t.rod_diameter_mm == ab.known.target.rod_diameter_mm
        assert t.rod_diameter_mm not in set(ab.rods["diameter_mm"])
        assert t.psf_sigma_px == ab.known.sensor.psf_sigma_px != rig.sensor.psf_sigma_px
    block = json.loads(model.read_text())["fit_info"]["bias_correction"]["illumination"]
    assert [tuple(la["position_mm"]) for la in block["lasers"]] == \
        [la.position_mm for la in ab.known.lasers]


def test_detect_takes_the_measured_rod_diameter_and_the_design_cameras(
        typical_render, tmp_path, monkeypatch, capsys):
    import calib.detect_dir

    out, rig, ab = typical_render
    got = []
    real = calib.detect_dir.detect_rods

    def spy(image, cam, X, Y, rod_diameter_mm, **kw):
        got.append((cam, rod_diameter_mm))
        return real(image, cam, X, Y, rod_diameter_mm=rod_diameter_mm, **kw)

    monkeypatch.setattr(calib.detect_dir, "detect_rods", spy)
    main(["detect", str(out), "--out", str(tmp_path / "obs.csv")])   # dark stub images
    capsys.readouterr()
    design = {c.id: c for c in rig.cameras}
    assert got and all(cam == design[cam.id] for cam, _ in got)
    assert {d for _, d in got} == {ab.known.target.rod_diameter_mm}
    assert ab.known.target.rod_diameter_mm != rig.target.rod_diameter_mm
    got.clear()
    main(["detect", str(out), "--out", str(tmp_path / "obs2.csv"), "--rod-diameter-mm", "8"])
    capsys.readouterr()
    assert {d for _, d in got} == {8.0}                  # the option wins
