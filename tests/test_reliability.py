"""Nothing lost, nothing silent: one writer, the entry point, outputs never overwrite inputs."""

import os
import stat
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from calib import synthetic
from calib.model import TABLE1
from experiments.cli_main import main
from tests.helpers import exit_status

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data"


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def _mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


# -- one writer; outputs honour the umask --------------------------------------------------

def test_cli_outputs_honour_the_umask(tmp_path, umask_022):
    model = tmp_path / "model.json"
    points = tmp_path / "points.csv"
    assert main(["calibrate", str(DATA / "hand_obs.csv"), "--out", str(model)]) == 0
    assert main(["measure", str(model), str(DATA / "hand_pairs.csv"), "--out", str(points)]) == 0
    record = tmp_path / ".linescan-written.json"            # calib.ledger: who wrote them
    assert _mode(model) == 0o644 and _mode(points) == 0o644 and _mode(record) == 0o644
    assert sorted(p.name for p in tmp_path.iterdir()) == [record.name, "model.json",
                                                          "points.csv"]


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



def test_outputs_are_fsynced_and_only_the_checksummed_cache_is_not(tmp_path, monkeypatch):
    import numpy as np

    from calib.fileio import write_atomic
    from sim.cache import RenderCache
    synced = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real(fd)))
    write_atomic(tmp_path / "out.txt", "x")
    assert len(synced) == 1                         # a user's output reaches the disk
    cache = RenderCache(tmp_path / "cache")
    key = cache.key(a=1)
    cache.put(key, np.arange(4.0))
    assert len(synced) == 1                         # a cache entry is not waited for...
    npy = next((tmp_path / "cache").rglob("*.npy"))
    npy.write_bytes(npy.read_bytes()[:-8])          # ...since a torn one fails its checksum
    with pytest.warns(UserWarning, match="corrupt|inconsistent"):
        assert cache.get(key) is None


def test_no_private_writer_left():
    """Every module writes through calib.fileio.write_atomic (no second atomic writer)."""
    for f in [*ROOT.glob("calib/*.py"), *ROOT.glob("sim/*.py"), *ROOT.glob("experiments/*.py")]:
        text = f.read_text()
        if f.name == "fileio.py":
            continue
        assert "mkstemp" not in text and "_write_atomic" not in text, f
        assert ".write_text(" not in text, f


# -- the entry point -----------------------------------------------------------------------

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
             "heavy = [m for m in ('numpy', 'pandas', 'scipy', 'mitsuba', 'drjit', 'matplotlib',"
             " 'numba', 'trimesh', 'cv2', 'dask') if m in sys.modules]\n"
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


# -- an output never overwrites an input ---------------------------------------------------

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


# -- arguments -----------------------------------------------------------------------------

SMALL = """
name = "small"
seed = 11
trials = 2
[[sweep]]
name = "n"
param = "n_translations"
values = [7, 9]
analytic_sigma_px = 0.05
[sweep.set]
"target.translations" = "$x"
"target.placement" = "zigzag"
"""


@pytest.fixture
def small_cfg(tmp_path):
    p = tmp_path / "small.toml"
    p.write_text(SMALL)
    return p


def _exit2(argv, capsys, phrase):
    assert exit_status(main, argv) == 2
    err = capsys.readouterr().err
    assert phrase in err and len(err.strip().splitlines()) == 1, err
    return err


@pytest.mark.parametrize("flag, value, phrase", [
    ("--workers", "-1", "must be >= 0, got -1"),
    ("--trials", "0", "must be >= 1, got 0"),
    ("--spp", "0", "must be >= 1, got 0"),
    ("--scheduler", "notaurl", "not a scheduler address"),
])
def test_sweep_bad_arguments(small_cfg, tmp_path, capsys, flag, value, phrase):
    out = tmp_path / "out"
    _exit2(["sweep", str(small_cfg), "--out", str(out), "--data", "analytic", "--quiet",
            flag, value], capsys, phrase)
    assert not out.exists()


@pytest.mark.parametrize("kw, phrase", [({"workers": -1}, "--workers"), ({"trials": 0}, "--trials"),
                                        ({"spp": 0}, "--spp"),
                                        ({"scheduler": "notaurl"}, "--scheduler")])
def test_sweep_api_refuses_bad_arguments(small_cfg, tmp_path, kw, phrase):
    from calib.errors import InputError
    from experiments import sweep
    with pytest.raises(InputError, match=phrase):
        sweep.run_sweep(small_cfg, tmp_path / "out", data="analytic", progress=False, **kw)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, phrase", [
    (["reproduce", "--seed", "-5"], "must be >= 0, got -5"),
    (["reproduce", "--trials", "0"], "must be >= 1, got 0"),
    (["reproduce", "--spp", "0"], "must be >= 1, got 0"),
    (["render", "--spp", "0", "--out", "x"], "must be >= 1, got 0"),
])
def test_other_bad_arguments(argv, phrase, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _exit2(argv, capsys, phrase)
    assert list(tmp_path.iterdir()) == []


def test_reproduce_api_refuses_negative_seed(tmp_path):
    from calib.errors import InputError
    from experiments import reproduce
    with pytest.raises(InputError, match="--seed"):
        reproduce.run(tmp_path / "r", data="analytic", trials=1, seed=-5, progress=False)


def test_placeholder_typo_in_config(tmp_path, capsys):
    cfg = tmp_path / "typo.toml"
    cfg.write_text(SMALL.replace('"$x"', '"$y"'))
    _exit2(["sweep", str(cfg), "--out", str(tmp_path / "out"), "--data", "analytic",
            "--workers", "0", "--quiet"], capsys, "unknown placeholder")
    assert not (tmp_path / "out").exists()


def test_bad_override_at_a_later_point_fails_before_anything_runs(tmp_path, capsys):
    cfg = tmp_path / "bad_point.toml"
    cfg.write_text(SMALL.replace("values = [7, 9]", "values = [7, -3]"))
    err = _exit2(["sweep", str(cfg), "--out", str(tmp_path / "out"), "--data", "analytic",
                  "--workers", "0", "--quiet"], capsys, "n_translations = -3 (point 1)")
    assert "translations" in err
    assert not (tmp_path / "out").exists()


# -- one owner per sweep folder; resumes only add trials -----------------------------------

def _sweep(cfg, out, **kw):
    from experiments import sweep
    kw.setdefault("workers", 0)
    return sweep.run_sweep(cfg, out, data="analytic", progress=False, **kw)


def test_second_run_on_a_locked_folder_is_refused(small_cfg, tmp_path, capsys):
    from calib.dirlock import folder_lock
    out = tmp_path / "out"
    out.mkdir()
    with folder_lock(out, what="sweep"):
        err = _exit2(["sweep", str(small_cfg), "--out", str(out), "--data", "analytic",
                      "--workers", "0", "--quiet"], capsys, "in use by another sweep")
        assert f"pid {os.getpid()}" in err
    assert not (out / "sweep.json").exists()
    assert _sweep(small_cfg, out)["chunks_run"] == 2        # free again afterwards


def test_resume_may_only_add_trials(small_cfg, tmp_path, capsys):
    from experiments import sweep
    out = tmp_path / "out"
    _sweep(small_cfg, out, trials=3, chunk_trials=1)
    before = sweep.load_results(out)
    _exit2(["sweep", str(small_cfg), "--out", str(out), "--data", "analytic", "--workers", "0",
            "--trials", "2", "--quiet"], capsys, "may only add trials")
    r = _sweep(small_cfg, out)                       # no --trials: the folder's 3, not config's 2
    assert r["n_trials"] == 3 and r["chunks_run"] == 0
    r = _sweep(small_cfg, out, trials=4, chunk_trials=1)
    assert r["chunks_run"] == 2                      # one new trial per point, nothing repeated
    after = sweep.load_results(out)
    assert len(after) == len(before) * 4 // 3
    assert not after.duplicated(["point", "trial", "data", "method"]).any()
    pd.testing.assert_frame_equal(after[after["trial"] < 3].reset_index(drop=True), before)
    other = small_cfg.with_name("other.toml")
    other.write_text(small_cfg.read_text().replace("seed = 11", "seed = 12"))
    _exit2(["sweep", str(other), "--out", str(out), "--data", "analytic", "--workers", "0",
            "--quiet"], capsys, "different settings (seed)")


def test_duplicated_parts_are_not_averaged_twice(small_cfg, tmp_path):
    import shutil

    from experiments import report, sweep
    a, b = tmp_path / "a", tmp_path / "b"
    _sweep(small_cfg, a, chunk_trials=1)
    _sweep(small_cfg, b, chunk_trials=2)             # same trials, other part boundaries
    for f in (b / "results.parquet").glob("part-*"):
        shutil.copy(f, a / "results.parquet" / f.name)
    got = sweep.load_results(a)
    pd.testing.assert_frame_equal(got, sweep.load_results(b), check_exact=True)
    agg = report.aggregate(got)
    assert set(agg["n_trials"]) == {2}


# -- corrupt files are detected ------------------------------------------------------------

def test_truncated_part_is_detected_and_recomputed(small_cfg, tmp_path, capsys):
    from experiments import sweep
    good, out = tmp_path / "good", tmp_path / "out"
    _sweep(small_cfg, good, chunk_trials=1)
    _sweep(small_cfg, out, chunk_trials=1)
    part = sorted((out / "results.parquet").glob("part-*"))[1]
    part.write_bytes(part.read_bytes()[:-40])        # truncated (a disk-full write, say)
    with pytest.raises(sweep.InputError, match="corrupt result part"):
        sweep.load_results(out)
    _exit2(["report", str(out), "--reports", str(tmp_path / "rep")], capsys,
           "corrupt result part")
    with pytest.warns(sweep.CorruptPartWarning, match=part.name):
        r = _sweep(small_cfg, out, chunk_trials=1)
    assert r["chunks_run"] == 1
    pd.testing.assert_frame_equal(sweep.load_results(out), sweep.load_results(good),
                                  check_exact=True)
    assert (out / "results.parquet" / f".corrupt-{part.name}").exists()   # kept aside


def test_part_with_flipped_byte_is_detected(small_cfg, tmp_path):
    from experiments import sweep
    _sweep(small_cfg, tmp_path / "out")
    part = sorted((tmp_path / "out" / "results.parquet").glob("part-*"))[0]
    raw = bytearray(part.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    part.write_bytes(bytes(raw))
    with pytest.raises(sweep.InputError, match=part.name):
        sweep.load_results(tmp_path / "out")


@pytest.mark.parametrize("text", ["{not json", "[]", '{"identity": {"name": "x"}}', ""])
def test_corrupt_sweep_json_is_one_line(small_cfg, tmp_path, capsys, text):
    out = tmp_path / "out"
    _sweep(small_cfg, out)
    (out / "sweep.json").write_text(text)
    for argv in (["sweep", str(small_cfg), "--out", str(out), "--data", "analytic",
                  "--workers", "0", "--quiet"], ["report", str(out), "--reports",
                                                 str(tmp_path / "rep")]):
        _exit2(argv, capsys, "corrupt sweep manifest")
    assert (out / "sweep.json").read_text() == text


# -- messages name the user's things -------------------------------------------------------

def _obs_variant(tmp_path, name, edit):
    df = synthetic.observe(TABLE1, synthetic.target_points(7))
    text = edit(df)
    p = tmp_path / name
    if isinstance(text, str):
        p.write_text(text)
    else:
        text.to_csv(p, index=False)
    return p


@pytest.mark.parametrize("name, edit, phrase", [
    ("header_only.csv", lambda d: d.head(0).to_csv(index=False),
     "header_only.csv: observations table is empty"),
    ("huge.csv", lambda d: d.assign(X_w=d.X_w.where(d.index != 3, 1e308)),
     ["coordinate out of range (1e+308 mm, limit ±1e+06 mm)", "huge.csv line 5"]),
    ("two_u.csv", None, None),
    ("fractional.csv", lambda d: d.assign(translation=d.translation.astype(float).where(
        d.index != 2, 1.5)), ["column 'translation' must hold integers >= 0, got 1.5",
                         "fractional.csv line 4"]),
])
def test_bad_observation_files(tmp_path, capsys, name, edit, phrase):
    if name == "two_u.csv":
        df = synthetic.observe(TABLE1, synthetic.target_points(7))
        df.insert(len(df.columns), "u2", df["u"])
        (tmp_path / name).write_text(df.to_csv(index=False).replace(",u2\n", ",u\n", 1))
        phrase = "two_u.csv: column(s) 'u' appear more than once"
    else:
        _obs_variant(tmp_path, name, edit)
    out = tmp_path / "m.json"
    phrases = [phrase] if isinstance(phrase, str) else phrase
    err = _exit2(["calibrate", str(tmp_path / name), "--out", str(out)], capsys, phrases[0])
    assert all(ph in err for ph in phrases), err
    assert not out.exists()


def test_bad_pair_names_file_and_line(tmp_path, capsys):
    model = tmp_path / "model.json"
    assert main(["calibrate", str(DATA / "hand_obs.csv"), "--out", str(model)]) == 0
    pairs = tmp_path / "pairs.csv"
    pairs.write_text("u1,u2\n1000,1000\n5000,1000\n")
    capsys.readouterr()
    err = _exit2(["measure", str(model), str(pairs), "--out", str(tmp_path / "p.csv")], capsys,
                 "pairs.csv line 3: u1 = 5000.0 px is off camera 1's sensor")
    assert "pair 1" not in err and "--invalid nan" in err
    assert not (tmp_path / "p.csv").exists()


def test_unknown_method_in_model_file(tmp_path, capsys):
    model = tmp_path / "model.json"
    assert main(["calibrate", str(DATA / "hand_obs.csv"), "--out", str(model)]) == 0
    model.write_text(model.read_text().replace('"method": "wang2022"', '"method": "foo"'))
    capsys.readouterr()
    err = _exit2(["measure", str(model), str(DATA / "hand_pairs.csv"), "--out",
                  str(tmp_path / "p.csv")], capsys, "unknown method 'foo'")
    assert "missing key" not in err


def test_write_error_names_the_users_path(tmp_path, capsys):
    out = tmp_path / "no_such_dir" / "model.json"
    err = _exit2(["calibrate", str(DATA / "hand_obs.csv"), "--out", str(out)], capsys,
                 str(out))
    assert ".tmp" not in err


# -- render protects its folder ------------------------------------------------------------

def test_render_refuses_a_folder_of_other_files(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "cam1_t00.png").write_bytes(b"my real camera image")
    (out / "notes.txt").write_text("keep me")
    _exit2(["render", "--translations", "2", "--quiet", "--out", str(out)], capsys,
           "is not an earlier 'linescan render' output")
    assert sorted(p.name for p in out.iterdir()) == ["cam1_t00.png", "notes.txt"]
    assert (out / "cam1_t00.png").read_bytes() == b"my real camera image"
    (tmp_path / "file").write_text("x")
    _exit2(["render", "--quiet", "--out", str(tmp_path / "file")], capsys, "is a file")


def test_render_refuses_a_folder_in_use(tmp_path, capsys):
    from calib.dirlock import folder_lock
    out = tmp_path / "busy"
    out.mkdir()
    with folder_lock(out, what="render"):
        _exit2(["render", "--quiet", "--out", str(out)], capsys, "in use by another render")
    assert list(out.iterdir()) == []                 # the lock file goes with its owner


def test_failed_render_leaves_the_folder_as_it_was(tmp_path, monkeypatch):
    from sim.outdir import render_folder
    out = tmp_path / "r"
    with render_folder(out) as st:
        (st / "cam1_t00.png").write_bytes(b"a")
        (st / "manifest.json").write_text('{"generator": "linescan render", "seed": 1}')
    with pytest.raises(RuntimeError):
        with render_folder(out) as st:
            (st / "cam1_t00.png").write_bytes(b"b")
            raise RuntimeError("renderer crashed")
    assert sorted(p.name for p in out.iterdir()) == ["cam1_t00.png", "manifest.json"]
    assert (out / "cam1_t00.png").read_bytes() == b"a"


@pytest.mark.render
def test_rerender_replaces_the_set(tmp_path, monkeypatch, capsys):
    import json
    monkeypatch.setenv("LINESCAN_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "ds"
    base = ["render", "--spp", "2", "--quiet", "--out", str(out)]
    assert main([*base, "--translations", "3", "--seed", "1"]) == 0
    (out / "notes.txt").write_text("mine")
    first = (out / "cam1_t00.png").read_bytes()
    capsys.readouterr()
    assert main([*base, "--translations", "2", "--seed", "2"]) == 0
    assert "removed 2 file(s) of the earlier render that this one does not write: " \
           "cam1_t02.png, cam2_t02.png" in capsys.readouterr().out
    names = sorted(p.name for p in out.iterdir())
    assert names == ["cam1_t00.png", "cam1_t01.png", "cam2_t00.png", "cam2_t01.png",
                     "manifest.json", "notes.txt", "rig.json", "targets.csv", "truth.csv"]
    man = json.loads((out / "manifest.json").read_text())
    assert man["seed"] == 2 and man["translations"] == 2
    assert (out / "cam1_t00.png").read_bytes() != first           # seed 2's, not seed 1's
    assert (out / "notes.txt").read_text() == "mine"
    # a foreign folder with --overwrite: rendered into, every file of the user's kept
    # (issue 17: cam1_t05.png is the user's image, not a render's)
    other = tmp_path / "other"
    other.mkdir()
    (other / "cam1_t05.png").write_bytes(b"the user's image")
    (other / "readme.txt").write_text("x")
    assert main(["render", "--spp", "2", "--quiet", "--translations", "2", "--overwrite",
                 "--out", str(other)]) == 0
    assert (other / "cam1_t05.png").read_bytes() == b"the user's image"
    assert (other / "readme.txt").exists() and (other / "cam1_t01.png").exists()


def test_render_errors_name_the_users_folder(tmp_path):
    from calib.errors import ImageError
    from sim.outdir import render_folder
    out = tmp_path / "r"
    with pytest.raises(ImageError) as info:
        with render_folder(out) as st:
            raise ImageError(f"cannot write image {str(st / 'cam1_t00.png')!r}")
    assert str(out / "cam1_t00.png") in str(info.value) and "staging" not in str(info.value)
    with pytest.raises(OSError) as info:
        with render_folder(out) as st:
            raise OSError(28, "No space left on device", str(st / "truth.csv"))
    assert info.value.filename == str(out / "truth.csv")


def test_a_bug_is_one_line_exit_1_and_its_traceback_on_request(monkeypatch, capsys):
    """Not bad input but a bug (an exception that is no LinescanError): one line naming
    it and where, status 1; LINESCAN_DEBUG=1 lets the traceback through."""
    import calib.cli_plan
    from calib.cli import main

    def boom(args):
        raise IndexError("index -3 is out of bounds for axis 0 with size 0")

    monkeypatch.setattr(calib.cli_plan, "cmd_plan", boom)
    monkeypatch.delenv("LINESCAN_DEBUG", raising=False)
    assert main(["plan", "--score"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "internal error: IndexError" in err
    assert "test_reliability.py:" in err and "Traceback" not in err
    monkeypatch.setenv("LINESCAN_DEBUG", "1")
    with pytest.raises(IndexError):
        main(["plan", "--score"])
