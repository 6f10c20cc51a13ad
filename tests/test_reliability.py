"""Nothing lost, nothing silent: one writer, the entry point, outputs never overwrite inputs."""

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from calib import synthetic
from calib.model import TABLE1
from experiments.cli_main import main

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data"


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def _mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


# -- one writer (issue 9 item 4; issue 10 item 7: the umask) ------------------------------

def test_cli_outputs_honour_the_umask(tmp_path, umask_022):
    model = tmp_path / "model.json"
    points = tmp_path / "points.csv"
    assert main(["calibrate", str(DATA / "hand_obs.csv"), "--out", str(model)]) == 0
    assert main(["measure", str(model), str(DATA / "hand_pairs.csv"), "--out", str(points)]) == 0
    assert _mode(model) == 0o644 and _mode(points) == 0o644
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.json", "points.csv"]


def test_render_cache_entries_honour_the_umask(tmp_path, umask_022):
    import numpy as np

    from sim.cache import RenderCache
    cache = RenderCache(tmp_path)
    key = cache.key(a=1)
    cache.put(key, np.arange(4.0))
    files = sorted(tmp_path.rglob("*"))
    assert [f.suffix for f in files if f.is_file()] == [".json", ".npy"]
    assert all(_mode(f) == 0o644 for f in files if f.is_file())
    np.testing.assert_array_equal(cache.get(key), np.arange(4.0))


def test_no_private_writer_left():
    """Every module writes through calib.fileio.write_atomic (no second atomic writer)."""
    for f in [*ROOT.glob("calib/*.py"), *ROOT.glob("sim/*.py"), *ROOT.glob("experiments/*.py")]:
        text = f.read_text()
        if f.name == "fileio.py":
            continue
        assert "mkstemp" not in text and "_write_atomic" not in text, f
        assert ".write_text(" not in text, f


# -- the entry point (issue 9 item 7) ------------------------------------------------------

def _run(code: str):
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})


def test_help_lists_every_verb_and_imports_nothing_heavy():
    r = _run("import sys, contextlib, io\n"
             "from experiments.cli_main import main\n"
             "buf = io.StringIO()\n"
             "with contextlib.redirect_stdout(buf):\n"
             "    try: main(['--help'])\n"
             "    except SystemExit: pass\n"
             "heavy = [m for m in ('pandas', 'scipy', 'mitsuba', 'drjit', 'matplotlib', 'numba',"
             " 'trimesh', 'cv2', 'dask') if m in sys.modules]\n"
             "print(heavy); print(buf.getvalue())")
    assert r.returncode == 0, r.stderr
    heavy, _, text = r.stdout.partition("\n")
    assert heavy == "[]", heavy
    for verb in ("calibrate", "measure", "detect", "render", "reproduce", "sweep", "report"):
        assert verb in text


def test_calib_cli_does_not_reach_up():
    text = (ROOT / "calib" / "cli.py").read_text()
    assert "sim." not in text and "experiments." not in text.replace("experiments.cli_main", "")


def test_a_broken_verb_fails_loudly(capsys, monkeypatch, tmp_path):
    from calib import cli
    (tmp_path / "broken_verb_mod.py").write_text("import no_such_module_xyz\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert cli.main(["calibrate", "--help"], (*cli.CALIB_VERB_MODULES, "broken_verb_mod")) == 1
    err = capsys.readouterr().err
    assert "broken_verb_mod" in err and "no_such_module_xyz" in err
    assert len(err.strip().splitlines()) == 1


def test_entry_point_is_the_top_floor():
    text = (ROOT / "pyproject.toml").read_text()
    assert 'linescan = "experiments.cli_main:main"' in text


# -- an output never overwrites an input (issue 10 item 1) ------------------------------

def _obs_csv(path):
    synthetic.observe(TABLE1, synthetic.target_points(7)).to_csv(path, index=False)
    return path


def _refused(argv, capsys, *unchanged, phrase="refusing to overwrite"):
    before = {p: Path(p).read_bytes() for p in unchanged}
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert phrase in err and len(err.strip().splitlines()) == 1, err
    for p, b in before.items():
        assert Path(p).read_bytes() == b, p


def test_calibrate_out_is_its_csv(tmp_path, capsys):
    obs = _obs_csv(tmp_path / "obs.csv")
    _refused(["calibrate", str(obs), "--out", str(obs)], capsys, obs)
    # through another spelling of the same file, and through a symlink
    _refused(["calibrate", str(obs), "--out", str(tmp_path / "." / "obs.csv")], capsys, obs)
    (tmp_path / "link.csv").symlink_to(obs)
    _refused(["calibrate", str(obs), "--out", str(tmp_path / "link.csv")], capsys, obs)


def test_measure_out_is_the_model_or_the_pairs(tmp_path, capsys):
    model = tmp_path / "model.json"
    pairs = tmp_path / "pairs.csv"
    pairs.write_bytes((DATA / "hand_pairs.csv").read_bytes())
    assert main(["calibrate", str(DATA / "hand_obs.csv"), "--out", str(model)]) == 0
    capsys.readouterr()
    for out in (model, pairs):
        _refused(["measure", str(model), str(pairs), "--out", str(out)], capsys, model, pairs)


def test_detect_out_is_an_input(tmp_path, capsys):
    d = tmp_path / "render"
    d.mkdir()
    (d / "targets.csv").write_text("translation,rod,X_w,Y_w\n0,0,0,0\n")
    (d / "cam1_t00.png").write_bytes(b"not really an image")
    files = [d / "targets.csv", d / "cam1_t00.png"]
    for out in files:
        _refused(["detect", str(d), "--out", str(out)], capsys, *files)
    _refused(["detect", str(d), "--out", str(tmp_path / "obs.csv"), "--report",
              str(d / "targets.csv")], capsys, *files)
    _refused(["detect", str(d), "--out", str(tmp_path / "obs.csv"), "--report",
              str(tmp_path / "obs.csv")], capsys, *files, phrase="same file")
    assert not (tmp_path / "obs.csv").exists()
