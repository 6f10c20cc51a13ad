"""``linescan measure``'s tables (calib.pairs_io): pandas-identical CSV text, Parquet, checks."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from calib import calibrate, save_model, synthetic
from calib.cli import main
from calib.errors import InputError
from calib.pairs_io import float_text, read_pairs, write_points


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("model") / "model.json"
    save_model(calibrate(synthetic.observe(synthetic.table1_rig(), synthetic.target_points(),
                                           0.43, np.random.default_rng(1))), p)
    return p


def test_float_text_is_what_pandas_writes():
    rng = np.random.default_rng(3)
    v = np.concatenate([
        rng.uniform(-1000, 1000, 20000),
        rng.normal(0, 1, 20000) * 10.0 ** rng.integers(-8, 20, 20000),
        rng.uniform(0, 2, 2000).round(3), np.arange(-50, 50) / 8.0, [0.0, -0.0, np.nan, np.inf,
        -np.inf, 1e-4, 9.999999999999999e-05, 1e10, 9999999999.999998, 1e16, 5e-324,
        1.7976931348623157e308, 0.1 + 0.2]])
    want = pd.DataFrame({"x": v}).to_csv(index=False, header=False).splitlines()
    got = float_text(v).to_pylist()
    want = ["" if w == '""' else w for w in want]        # pandas quotes a lone empty field
    assert got == want


def test_csv_other_columns_copied_and_new_ones_exact(tmp_path):
    src = tmp_path / "p.csv"
    src.write_text('name,u1,u2,note\n"a,b",1000.5, 1001 ,x\nc"d,nan,3,"two\nlines"\n'
                   'e,NA,,007\n')
    pairs = read_pairs(src)
    np.testing.assert_array_equal(pairs.u1, [1000.5, np.nan, np.nan])
    np.testing.assert_array_equal(pairs.u2, [1001.0, 3.0, np.nan])
    X = np.array([0.1 + 0.2, np.nan, 1.0])
    out = tmp_path / "o.csv"
    write_points(out, pairs, {"X_w": X})
    text = out.read_text()
    assert text.splitlines()[0] == "name,u1,u2,note,X_w"
    assert '"a,b",1000.5,1001.0,x,0.30000000000000004' in text
    got = pd.read_csv(out, dtype={"note": str})
    assert got["name"].tolist() == ["a,b", 'c"d', "e"]
    assert got["note"].tolist() == ["x", "two\nlines", "007"]      # copied, not re-typed
    np.testing.assert_array_equal(got["X_w"], X)


@pytest.mark.parametrize("text, phrase", [
    ("", "file is empty"),
    ("u1,u2\n", "no pairs"),
    ("u1,v2\n1,2\n", "missing column"),
    ("u1,u2,u1\n1,2,3\n", "more than once"),
    ("u1,u2\n1000,1000\n1000,abc\n", "line 3: column 'u2' is not numeric: 'abc'"),
    ("u1,u2\n1,2,3\n", "malformed CSV"),
])
def test_bad_csv_is_an_input_error(tmp_path, text, phrase):
    src = tmp_path / "p.csv"
    src.write_text(text)
    with pytest.raises(InputError, match=phrase):
        read_pairs(src)


def test_parquet_in_and_out_same_numbers_as_csv(tmp_path, model_file):
    rng = np.random.default_rng(1)
    df = pd.DataFrame({"id": np.arange(50), "u1": rng.uniform(200, 1800, 50),
                       "u2": rng.uniform(200, 1800, 50), "tag": ["p"] * 50})
    df.to_csv(tmp_path / "p.csv", index=False)
    df.to_parquet(tmp_path / "p.parquet", index=False)
    runs = {}
    for src, dst in (("p.csv", "a.csv"), ("p.parquet", "b.parquet"), ("p.parquet", "c.csv"),
                     ("p.csv", "d.parquet")):
        assert main(["measure", str(model_file), str(tmp_path / src), "--out",
                     str(tmp_path / dst), "--invalid", "nan"]) == 0
        runs[dst] = (pd.read_parquet if dst.endswith("parquet") else pd.read_csv)(tmp_path / dst)
    b = runs["b.parquet"]
    assert b["id"].dtype == np.int64 and b["tag"].tolist() == ["p"] * 50   # types kept
    for got in runs.values():
        for c in ("u1", "u2", "X_w", "Y_w", "sigma_X", "sigma_Y"):
            np.testing.assert_array_equal(got[c].to_numpy(float), b[c].to_numpy(float))
    assert open(tmp_path / "a.csv").read() == open(tmp_path / "c.csv").read()


@pytest.mark.parametrize("extra, all_float", [
    ({"id": np.arange(11), "tag": list("abcabcabcab")}, False), ({}, False), ({}, True)])
def test_parquet_written_a_row_group_at_a_time(tmp_path, monkeypatch, extra, all_float):
    """The Parquet output is streamed in row groups of PARQUET_GROUP_ROWS (here 4 of 11 rows)
    and reads back as what one pq.write_table of the same table gives: values, types,
    schema and pandas metadata; the float columns carry no dictionary, the other
    dictionary-encodable ones do (as write_table's default); an all-float table too."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from calib import pairs_io
    monkeypatch.setattr(pairs_io, "PARQUET_GROUP_ROWS", 4)
    rng = np.random.default_rng(2)
    pd.DataFrame({**extra, "u1": rng.uniform(0, 2048, 11), "u2": rng.uniform(0, 2048, 11)}
                 ).to_parquet(tmp_path / "p.parquet", index=False)
    pairs = read_pairs(tmp_path / "p.parquet")
    new = {"X_w": rng.normal(size=11)}
    if not all_float:
        new.update(n=np.arange(11, dtype=np.int8), flag=np.arange(11) % 2 == 0)
    write_points(tmp_path / "o.parquet", pairs, new)
    want = pairs.table
    for name, v in new.items():
        want = want.append_column(name, pa.array(v))
    pq.write_table(want, tmp_path / "want.parquet")
    got = pq.ParquetFile(tmp_path / "o.parquet")
    assert got.metadata.num_row_groups == 3
    assert got.read().equals(pq.read_table(tmp_path / "want.parquet"), check_metadata=True)
    for g in range(3):
        for i in range(got.metadata.num_columns):
            col = got.metadata.row_group(g).column(i)
            coded = col.path_in_schema in ("id", "tag", "n")
            assert col.has_dictionary_page == coded, (col.path_in_schema, col.encodings)


def test_parquet_bad_input(tmp_path, model_file, capsys):
    (tmp_path / "x.parquet").write_text("not parquet")
    pd.DataFrame({"u1": ["a"], "u2": [1.0]}).to_parquet(tmp_path / "s.parquet")
    for name, phrase in (("x.parquet", "not a Parquet file"), ("s.parquet", "not numeric")):
        assert main(["measure", str(model_file), str(tmp_path / name), "--out",
                     str(tmp_path / "o.csv")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and phrase in err, err
    pd.DataFrame({"u1": [1000.0, np.nan], "u2": [1000.0, 1000.0]}).to_parquet(
        tmp_path / "n.parquet")
    assert main(["measure", str(model_file), str(tmp_path / "n.parquet"), "--out",
                 str(tmp_path / "o.csv")]) == 2
    assert "n.parquet row 2" in capsys.readouterr().err
    assert not (tmp_path / "o.csv").exists()
