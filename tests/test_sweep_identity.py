"""A sweep's result part carries the sweep's identity (experiments/sweepdir.py)."""

from __future__ import annotations

import json

import pandas as pd
import pyarrow.parquet as pq
import pytest

from experiments import sweep
from experiments.sweepdir import STAMP_KEY, foreign, identity_hash, read_manifest

CFG = """name = "t"
seed = {seed}
trials = 1
[[sweep]]
name = "s"
param = "pixel_sigma_px"
values = [0.1, 0.2]
analytic_sigma_px = "$x"
analytic_only = true
"""


def _run(tmp_path, out, seed=1, trials=2):
    cfg = tmp_path / f"cfg{seed}.toml"
    cfg.write_text(CFG.format(seed=seed))
    return sweep.run_sweep(cfg, tmp_path / out, trials=trials, workers=0, data="analytic",
                           progress=False, chunk_trials=1)


def _parts(folder):
    return sorted((folder / "results.parquet").glob("part-*.parquet"))


def test_each_part_is_stamped_with_the_sweeps_identity_point_and_trials(tmp_path):
    _run(tmp_path, "a")
    ident = read_manifest(tmp_path / "a")["identity"]
    for f in _parts(tmp_path / "a"):
        stamp = json.loads(pq.read_schema(f).metadata[STAMP_KEY])
        df = pd.read_parquet(f)
        assert stamp == {"sweep": identity_hash(ident), "point": int(df["point"].iloc[0]),
                         "trials": [int(df["trial"].min()), int(df["trial"].max())]}
    f = _parts(tmp_path / "a")[0]
    assert foreign(f, 0, range(0, 1), ident) is None
    assert "sweep" in foreign(f, 0, range(0, 1), {**ident, "seed": 2})
    assert "point" in foreign(f, 1, range(0, 1), ident)


def test_a_part_of_another_sweep_is_rerun_not_counted(tmp_path):
    _run(tmp_path, "a")
    _run(tmp_path, "b", seed=2)
    good = sweep.load_results(tmp_path / "a")
    mine = _parts(tmp_path / "a")[0]
    theirs = next(f for f in _parts(tmp_path / "b") if f.name[:18] == mine.name[:18])
    mine.unlink()
    (mine.parent / theirs.name).write_bytes(theirs.read_bytes())    # same point and trials
    with pytest.raises(sweep.InputError, match="part of another sweep"):
        sweep.load_results(tmp_path / "a")
    with pytest.warns(sweep.ForeignPartWarning, match=theirs.name):
        r = _run(tmp_path, "a")
    assert r["chunks_run"] == 1
    pd.testing.assert_frame_equal(sweep.load_results(tmp_path / "a"), good, check_exact=True)


def test_a_part_renamed_to_other_trials_is_rerun(tmp_path):
    _run(tmp_path, "a")
    good = sweep.load_results(tmp_path / "a")
    f = _parts(tmp_path / "a")[0]                       # point 0, trial 0
    f.rename(f.with_name(f.name.replace("-t00000-00000-", "-t00001-00001-")))
    other = next(p for p in _parts(tmp_path / "a") if "-p0000-t00001-00001-" in p.name
                 and p.name != f.name.replace("-t00000-00000-", "-t00001-00001-"))
    other.unlink()                                      # the renamed one now claims trial 1
    with pytest.warns(sweep.ForeignPartWarning):
        r = _run(tmp_path, "a")
    assert r["chunks_run"] == 2                         # trials 0 and 1 of point 0 again
    pd.testing.assert_frame_equal(sweep.load_results(tmp_path / "a"), good, check_exact=True)
