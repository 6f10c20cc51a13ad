"""One rig reader: a rig file that renders is read the same way by every verb with --rig.

``calib.rig.load_rig`` is the reader of ``linescan render``; the bias correction
(``calib.lasers.read_illumination``, ``calibrate``/``crossval --correct-bias --rig``) and
the planner (``calib.plan_rig.read_rig``, ``plan --rig``) must accept exactly the files it
accepts, with the merge rules of ``docs/rig.md``, and give the same lasers.
"""

from __future__ import annotations

import json

import pytest

from calib import synthetic
from calib.cli import main
from calib.errors import RigError
from calib.lasers import illumination_from_rig, read_illumination
from calib.model import TABLE1
from calib.modelfile import cameras_to_json
from calib.plan_rig import read_rig
from calib.rig import load_rig
from experiments import protocol

#: Partial rig files that `render` accepts (they set only the keys they change). The
#: first two were refused by `calibrate --correct-bias --rig` before the one reader.
PARTIAL_RIGS = {
    "one_laser_moved": "[[lasers]]\nid = 1\nposition_mm = [-1300.0, -520.0, 0.0]\n",
    "rod_diameter_only": "[target]\nrod_diameter_mm = 8.0\n",
    "laser_by_position": "[[lasers]]\nthickness_mm = 1.5\n",
    "psf_and_offset": "[sensor]\npsf_sigma_px = 1.1\n[misalignment]\n"
                      "laser_offset_mm = [0.4, -0.2]\n",
}

#: Files `render` refuses; every reader must refuse them with the same message.
BAD_RIGS = {
    "misspelt_laser_key": ("[[lasers]]\nid = 1\npositon_mm = [0.0, 0.0, 0.0]\n",
                           "unknown key 'lasers[1].positon_mm'"),
    "huge_rod": ("[target]\nrod_diameter_mm = 1000.0\n", "must be < spacing_mm"),
    "duplicate_laser_id": ("[[lasers]]\nid = 1\npower = 0.5\n[[lasers]]\nid = 1\npower = 2.0\n",
                           "two [[lasers]] entries with id = 1"),
    "duplicate_camera_id": ("[[cameras]]\nid = 2\ntx_mm = 0.0\n[[cameras]]\nid = 2\n"
                            "tz_mm = 1400.0\n", "two [[cameras]] entries with id = 2"),
    "laser_behind_plate": ("[[lasers]]\nid = 2\nposition_mm = [1275.0, -515.0, -80.0]\n",
                           "behind the plate"),
    "unknown_id": ("[[lasers]]\nid = 3\npower = 1.0\n", "lasers.id = 3 is not one of"),
}


def _write(tmp_path, name, text):
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return p


def _fake_render(tmp_path, rig):
    """A folder laid out as `linescan render` leaves it, for the rig parts (rig/manifest)."""
    d = tmp_path / "render"
    d.mkdir()
    cameras_to_json(rig.cameras, d / "rig.json")
    (d / "manifest.json").write_text(json.dumps({"generator": "linescan render",
                                                  "rig": rig.to_dict()}))
    return d


@pytest.mark.parametrize("name", sorted(PARTIAL_RIGS))
def test_every_reader_gives_the_lasers_render_uses(tmp_path, name):
    path = _write(tmp_path, name, PARTIAL_RIGS[name])
    rig = load_rig(path)                                   # what `render` reads
    ill = read_illumination(path)                          # calibrate/crossval --rig
    assert ill == illumination_from_rig(rig)
    assert read_rig(path).illumination == ill              # plan --rig
    assert read_illumination(_fake_render(tmp_path, rig)) == ill   # --rig RENDER_DIR
    for got, want in zip(ill.lasers, rig.lasers, strict=True):
        assert (got.position_mm, got.aim_mm, got.fan_deg, got.thickness_mm, got.power,
                got.offset_mm) == (want.position_mm, want.aim_mm, want.fan_deg,
                                   want.thickness_mm, want.power, want.offset_mm)
    assert ill.rod_diameter_mm == rig.target.rod_diameter_mm
    assert ill.psf_sigma_px == rig.sensor.psf_sigma_px
    assert len(ill.lasers) == 2       # a file that sets one laser keeps the other


def test_a_partial_file_changes_only_what_it_sets(tmp_path):
    base = read_illumination(None)
    assert base == read_illumination("scenes/default.toml")
    moved = read_illumination(_write(tmp_path, "m", PARTIAL_RIGS["one_laser_moved"]))
    assert moved.lasers[1] == base.lasers[1] and moved.rod_diameter_mm == base.rod_diameter_mm
    assert moved.lasers[0].position_mm == (-1300.0, -520.0, 0.0)
    assert moved.lasers[0].aim_mm == base.lasers[0].aim_mm
    by_pos = read_illumination(_write(tmp_path, "p", PARTIAL_RIGS["laser_by_position"]))
    assert by_pos.lasers[0].thickness_mm == 1.5 and by_pos.lasers[1] == base.lasers[1]


@pytest.mark.parametrize("name", sorted(BAD_RIGS))
def test_every_reader_refuses_what_render_refuses(tmp_path, name):
    text, match = BAD_RIGS[name]
    path = _write(tmp_path, name, text)
    messages = []
    for reader in (load_rig, read_illumination, read_rig):
        with pytest.raises(RigError) as exc:
            reader(path)
        messages.append(str(exc.value))
    assert len(set(messages)) == 1 and match in messages[0], messages


@pytest.fixture(scope="module")
def obs_csv(tmp_path_factory):
    obs = synthetic.observe(TABLE1, protocol.calibration_points("wang2022"))
    p = tmp_path_factory.mktemp("obs") / "obs.csv"
    obs.to_csv(p, index=False, float_format="%.17g")
    return p


def test_cli_file_and_render_folder_give_bit_identical_models(tmp_path, obs_csv, capsys):
    path = _write(tmp_path, "one_laser_moved", PARTIAL_RIGS["one_laser_moved"])
    folder = _fake_render(tmp_path, load_rig(path))
    outs = []
    for i, rig_arg in enumerate((path, folder, folder / "rig.json")):
        out = tmp_path / f"model{i}.json"
        assert main(["calibrate", str(obs_csv), "--correct-bias", "--rig", str(rig_arg),
                     "--out", str(out)]) == 0, capsys.readouterr().err
        outs.append(out.read_bytes())
    assert outs[0] == outs[1] == outs[2]
    block = json.loads(outs[0])["fit_info"]["bias_correction"]["illumination"]
    assert block["lasers"][0]["position_mm"] == [-1300.0, -520.0, 0.0]
    assert block["lasers"][1]["position_mm"] == list(load_rig().lasers[1].position_mm)


@pytest.mark.parametrize("verb", ["calibrate", "crossval", "plan"])
def test_cli_verbs_accept_a_partial_rig_file(tmp_path, obs_csv, capsys, verb):
    path = _write(tmp_path, "rod_diameter_only", PARTIAL_RIGS["rod_diameter_only"])
    out = tmp_path / "out"
    argv = {"calibrate": ["calibrate", str(obs_csv), "--correct-bias", "--rig", str(path),
                          "--out", str(out) + ".json"],
            "crossval": ["crossval", str(obs_csv), "--correct-bias", "--rig", str(path),
                         "--out", str(out), "--grid", "3", "3"],
            "plan": ["plan", "--rig", str(path), "--score", "--no-bias"]}[verb]
    assert main(argv) == 0, capsys.readouterr().err


@pytest.mark.parametrize("verb", ["calibrate", "plan"])
def test_cli_verbs_refuse_what_render_refuses(tmp_path, obs_csv, capsys, verb):
    text, match = BAD_RIGS["misspelt_laser_key"]
    path = _write(tmp_path, "bad", text)
    argv = {"calibrate": ["calibrate", str(obs_csv), "--correct-bias", "--rig", str(path),
                          "--out", str(tmp_path / "m.json")],
            "plan": ["plan", "--rig", str(path), "--score", "--no-bias"]}[verb]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1
    assert not (tmp_path / "m.json").exists()
