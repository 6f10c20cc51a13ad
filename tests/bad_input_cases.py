"""The bad-input table: one row per class of bad input or fault.

Each :class:`Case` is a ``linescan`` command line run against fixture files the row
builds in its own empty folder, with what must come out of it. The harness is
``tests/test_bad_input_table.py``; it checks, for every row:

- the exit status is ``exit``;
- for exit 2, stderr is exactly one line starting with ``linescan <verb>: error:``;
- ``phrase`` (a regular expression, case-insensitive; ``{d}`` stands for the row's
  folder) is found in that line (for other exit statuses: in stdout + stderr); the
  line names no hidden temporary file (``.name.XXXX.tmp``);
- no ``Traceback`` anywhere, no hang (``timeout`` seconds);
- every fixture file is byte for byte unchanged afterwards (``may_change``: globs an
  accepted command may rewrite, e.g. its own earlier output);
- a refused command (exit 2) leaves no new file or folder behind (``allow_new``:
  glob patterns that may appear);
- ``check(d)``, when given, returns None (e.g. no duplicated sweep rows);
  ``umask_out`` names an output whose mode must honour the umask.

Paths in ``argv`` are written ``{d}/name``: ``{d}`` is the row's folder (also the
working directory of the command). ``rule`` names the reliability rule of
:data:`RULES` the row checks (such rows failed before that rule was enforced).
Rows run in-process unless ``mode="subprocess"``
(hangs that spawn processes, signals, process-wide state such as the Mitsuba variant).

To add a class: append a ``Case`` to :data:`CASES`; build its files with the helpers
below (each returns a ``builder(d: Path)``).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

Builder = Callable[[Path], None]

#: The reliability rules a row's ``rule`` may name.
RULES = {
    "no-overwrite": "an output never overwrites an input (compared as files, not strings)",
    "scalar-variant": "the scalar Mitsuba variant renders",
    "one-owner": "a sweep folder has one owner at a time; a resume only adds trials",
    "corrupt-file": "corrupt files are detected, not trusted",
    "argument": "impossible arguments are refused before anything runs",
    "render-folder": "render refuses a folder that is not its own earlier output",
    "message": "messages name the user's things (path, line, value)",
    "its-own": "a verb replaces only a file it wrote itself, unchanged since (calib.ledger)",
    "other": "a fault found while building this table",
}


@dataclass(frozen=True)
class Case:
    id: str
    argv: tuple[str, ...]
    files: tuple[Builder, ...] = ()
    exit: int = 2
    phrase: str = ""
    mode: str = "inproc"            # "inproc": calib.cli.main(argv); "subprocess": linescan
    timeout: float = 60.0
    render: bool = False            # renders (pytest mark ``render``)
    rule: str | None = None         # key of RULES this row checks
    allow_new: tuple[str, ...] = ()  # globs (relative to {d}) a refused command may create
    may_change: tuple[str, ...] = ()  # globs of fixture files an accepted command may rewrite
    umask_out: str | None = None    # exit 0 rows: this output must honour the umask
    check: Callable | None = None   # check(d) -> problem text or None, run after the command
    interrupt_when: str | None = None  # subprocess: SIGINT once this glob exists under {d}
    verb: str | None = None         # expected "linescan <verb>: error:" (default argv[0])

    def prefix(self) -> str:
        verb = self.verb if self.verb is not None else self.argv[0]
        return f"linescan {verb}: error:" if verb else "linescan: error:"


def snapshot(root: Path) -> dict[str, str]:
    """``relative path -> sha256`` of every file (``"dir"`` / ``"link:target"`` otherwise)."""
    snap = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            rel = str(p.relative_to(root))
            if p.is_symlink():
                snap[rel] = f"link:{os.readlink(p)}"
            elif p.is_dir():
                snap[rel] = "dir"
            else:
                snap[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return snap


#: ``calibrate --correct-bias --rig {d}/rig.toml`` of the good observations, to {d}/m.json.
CAL_BC = ("calibrate", "{d}/obs.csv", "--correct-bias", "--rig", "{d}/rig.toml",
          "--out", "{d}/m.json")


# --------------------------------------------------------------------------- fixtures


@functools.cache
def _good_obs_csv() -> str:
    from calib import synthetic
    from calib.model import TABLE1
    return synthetic.observe(TABLE1, synthetic.target_points(7)).to_csv(index=False)


def _good_obs():
    import io

    import pandas as pd
    return pd.read_csv(io.StringIO(_good_obs_csv()))


@functools.cache
def _good_model_json() -> str:
    from calib import calibrate
    from calib.modelfile import model_to_dict
    return json.dumps(model_to_dict(calibrate(_good_obs())), indent=1)


def text(name: str, content: str | bytes) -> Builder:
    """A file with exactly this content (str as UTF-8)."""
    def build(d: Path) -> None:
        p = d / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(content.encode() if isinstance(content, str) else content)
    return build


def obs(name: str = "obs.csv", edit: Callable | None = None) -> Builder:
    """The paper's 7 x 8 target seen by Table 1's cameras, noise-free; ``edit(df) -> df``."""
    def build(d: Path) -> None:
        if edit is None:
            (d / name).write_text(_good_obs_csv())
            return
        df = _good_obs()
        df = edit(df)
        df.to_csv(d / name, index=False)
    return build


def targets_csv(name: str = "targets.csv", dx_mm: float = 0.0) -> Builder:
    """The targets of the good observations (``obs()``), every X_w moved by ``dx_mm``."""
    def build(d: Path) -> None:
        from calib import synthetic
        t = synthetic.target_points(7)
        t.assign(X_w=t["X_w"] + dx_mm).to_csv(d / name, index=False)
    return build


def _set(row: int, col: str, value):
    def edit(df):
        df[col] = df[col].astype(object)
        df.loc[row, col] = value
        return df
    return edit


def model(name: str = "model.json", edit: Callable | None = None) -> Builder:
    """A model file calibrated from :func:`obs`; ``edit(dict) -> dict`` corrupts it."""
    def build(d: Path) -> None:
        doc = json.loads(_good_model_json())
        if edit is not None:
            doc = edit(doc)
        (d / name).write_text(json.dumps(doc, indent=1))
    return build


def _model_set(key: str, value):
    def edit(doc):
        doc[key] = value
        return doc
    return edit


def _cam_set(i: int, key: str, value):
    def edit(doc):
        doc["cameras"][i][key] = value
        return doc
    return edit


def pairs(content: str = "u1,u2\n1000,1000\n900,1100\n", name: str = "pairs.csv") -> Builder:
    return text(name, content)


def detect_dir(name: str = "d", *, rig: bool = True, n: int = 2, mutate: Callable | None = None,
               ext: str = "png") -> Builder:
    """A rendered-like folder (``tests.helpers.make_dir``); ``mutate(folder)`` breaks it."""
    def build(d: Path) -> None:
        from tests.helpers import make_dir
        make_dir(d / name, rig=rig, n_translations=n, ext=ext)
        if mutate is not None:
            mutate(d / name)
    return build


def _write_png(rel: str, img):
    def mutate(folder: Path) -> None:
        import cv2
        assert cv2.imwrite(str(folder / rel), img)
    return mutate


def _truncate(rel: str):
    def mutate(folder: Path) -> None:
        data = (folder / rel).read_bytes()
        (folder / rel).write_bytes(data[: len(data) // 2])
    return mutate


def _unlink(rel: str):
    def mutate(folder: Path) -> None:
        (folder / rel).unlink()
    return mutate


def _put(rel: str, content: str | bytes):
    def mutate(folder: Path) -> None:
        (folder / rel).write_bytes(content.encode() if isinstance(content, str) else content)
    return mutate


def _copy(src: str, dst: str):
    def mutate(folder: Path) -> None:
        (folder / dst).write_bytes((folder / src).read_bytes())
    return mutate


def _targets_edit(edit: Callable):
    def mutate(folder: Path) -> None:
        import pandas as pd
        df = pd.read_csv(folder / "targets.csv")
        edit(df).to_csv(folder / "targets.csv", index=False)
    return mutate


def _all(*fns):
    def mutate(folder: Path) -> None:
        for f in fns:
            f(folder)
    return mutate


def symlink(name: str, target: str) -> Builder:
    def build(d: Path) -> None:
        (d / name).symlink_to(d / target)
    return build


def hardlink(name: str, target: str) -> Builder:
    def build(d: Path) -> None:
        (d / name).hardlink_to(d / target)
    return build


def folder(name: str) -> Builder:
    def build(d: Path) -> None:
        (d / name).mkdir(parents=True, exist_ok=True)
    return build


def written_by(name: str, content: str | bytes, writer: str, edited: bool = False) -> Builder:
    """``name`` with ``content``, recorded (calib.ledger) as ``writer``'s output; with
    ``edited``, changed by hand after that verb wrote it."""
    def build(d: Path) -> None:
        from calib import ledger
        from calib.fileio import write_atomic
        (d / name).parent.mkdir(parents=True, exist_ok=True)
        with ledger.writing_as(writer):
            write_atomic(d / name, content)
        if edited:
            with open(d / name, "ab") as fh:
                fh.write(b"# the user's note\n")
    return build


#: A sweep config of 1 point x 1 trial, analytic only: a fast run when accepted.
SWEEP_OK = """name = "t"
seed = 1
trials = 1
[[sweep]]
name = "s"
param = "pixel_sigma_px"
values = [0.1]
analytic_sigma_px = "$x"
analytic_only = true
"""


def sweep_cfg(body: str = SWEEP_OK, name: str = "cfg.toml") -> Builder:
    return text(name, body)


def prior_sweep(body: str = SWEEP_OK, out: str = "sw", trials: int = 2,
                mutate: Callable | None = None) -> Builder:
    """``cfg.toml`` and a finished analytic sweep of it in ``{d}/<out>`` (through the API)."""
    def build(d: Path) -> None:
        from experiments import sweep
        (d / "cfg.toml").write_text(body)
        sweep.run_sweep(d / "cfg.toml", d / out, trials=trials, workers=0, data="analytic",
                        progress=False)
        if mutate is not None:
            mutate(d / out)
    return build


def _corrupt_first_part(sw: Path) -> None:
    part = sorted((sw / "results.parquet").glob("part-*.parquet"))[0]
    data = part.read_bytes()
    part.write_bytes(data[: len(data) // 2])


def _swap_in_foreign_part(sw: Path) -> None:
    """Replace the part of point 0 by the same point's part of another sweep (seed 2)."""
    from experiments import sweep
    cfg = sw.parent / "other.toml"
    cfg.write_text(SWEEP_OK.replace("seed = 1", "seed = 2"))
    sweep.run_sweep(cfg, sw.parent / "other", trials=2, workers=0, data="analytic",
                    progress=False)
    for f in (sw / "results.parquet").glob("part-p0000-*.parquet"):
        f.unlink()
    for f in (sw.parent / "other" / "results.parquet").glob("part-p0000-*.parquet"):
        (sw / "results.parquet" / f.name).write_bytes(f.read_bytes())


def _foreign_set_aside(d: Path) -> str | None:
    """A ``check``: the foreign part is set aside and its trials re-run (one set, 2 trials)."""
    import pandas as pd
    if not list((d / "sw" / "results.parquet").glob(".foreign-part-p0000-*.parquet")):
        return "the part of another sweep was not set aside"
    problem = sweep_complete(2)(d)
    if problem:
        return problem
    parts = (d / "sw" / "results.parquet").glob("part-*.parquet")
    df = pd.concat([pd.read_parquet(f) for f in parts])
    other = pd.concat([pd.read_parquet(f) for f in (d / "other" / "results.parquet").glob("p*")])
    return "rows of the other sweep are counted" if df["rms_x_mm"].isin(
        other["rms_x_mm"]).any() else None


def _parts_readable(d: Path) -> str | None:
    import pandas as pd
    for f in sorted((d / "sw" / "results.parquet").glob("part-*.parquet")):
        try:
            pd.read_parquet(f)
        except Exception as exc:            # noqa: BLE001 - any unreadable part is the finding
            return f"{f.name} is unreadable: {type(exc).__name__}"
    return None


def sweep_complete(n_trials: int, out: str = "sw"):
    """A ``check``: every part readable, each (point, trial, data, method) once, n_trials."""
    def check(d: Path) -> str | None:
        import pandas as pd
        parts = sorted((d / out / "results.parquet").glob("part-*.parquet"))
        try:
            df = pd.concat([pd.read_parquet(f) for f in parts], ignore_index=True)
        except Exception as exc:            # noqa: BLE001 - any unreadable part is the finding
            return f"a part is unreadable: {type(exc).__name__}: {exc}"
        dup = int(df.duplicated(["point", "trial", "data", "method"]).sum())
        if dup:
            return f"{dup} duplicated rows"
        if sorted(df["trial"].unique()) != list(range(n_trials)):
            return f"trials {sorted(df['trial'].unique())}, expected 0..{n_trials - 1}"
        return None
    return check



_SWEEP_SET = """name = "t"
seed = 1
trials = 1
[[sweep]]
name = "s"
param = "{param}"
values = {values}
analytic_sigma_px = 0.1
[sweep.set]
"{key}" = {value}
"""

_SWEEP_RIG = SWEEP_OK.replace('trials = 1\n', 'trials = 1\n[rig]\n{rig}\n')

OBS = ("{d}/obs.csv", "--out", "{d}/model.json")
MEASURE = ("measure", "{d}/model.json", "{d}/pairs.csv", "--out", "{d}/points.csv")
DETECT = ("detect", "{d}/d", "--out", "{d}/obs.csv")
SWEEP = ("sweep", "{d}/cfg.toml", "--out", "{d}/sw", "--data", "analytic", "--workers", "0",
         "--quiet")
RENDER_FAST = ("--translations", "1", "--spp", "1", "--no-cache", "--quiet")
REPRO = ("reproduce", "--reports", "{d}/rep", "--data", "analytic", "--trials", "1", "--quiet")

_flat_sat = np.full((30, 2048), 65535, np.uint16)
_narrow = np.full((30, 2), 100, np.uint16)
_wide = np.full((30, 1024), 100, np.uint16)

def _manifest_sensor(**edit) -> str:
    """A render's manifest.json with the default sensor, ``edit`` applied (None: key removed)."""
    from calib.rig import load_rig
    sensor = load_rig().to_dict()["sensor"]
    sensor.update(edit)
    sensor = {k: v for k, v in sensor.items() if v is not None}
    return json.dumps({"generator": "linescan render", "rig": {"sensor": sensor}})


#: A line of 8 rods clipped at the default sensor's full well (~3964 DN, below 4095).
_full_well_clipped = np.full((30, 2048), 100, np.uint16)
for _u in range(300, 1900, 200):
    _full_well_clipped[:, _u - 3:_u + 4] = 3964


def _noninvertible_obs(d: Path) -> None:
    # k1 = -3 folds Eq. 7 at |x| = 1/3, inside camera 1's field (tests/test_bad_input.py)
    from calib import synthetic
    from calib.model import TABLE1
    rig = (TABLE1[0].replace(k1=-3.0, k2=0.0), TABLE1[1])
    synthetic.observe(rig, synthetic.target_points()).to_csv(d / "obs.csv", index=False)


def _two_u_columns(d: Path) -> None:
    lines = _good_obs_csv().splitlines()
    header = lines[0] + ",u"
    col = lines[0].split(",").index("u")
    body = [f"{ln},{ln.split(',')[col]}" for ln in lines[1:]]
    (d / "obs.csv").write_text("\n".join([header, *body]) + "\n")


#: A rig of 2 sensor rows: a render of 1 translation at 1 spp takes well under a second.
TINY_RIG = "[sensor]\nrows = 2\n"


def _prior_render(n: int) -> Builder:
    """``{d}/out``: an earlier ``linescan render`` of ``n`` translations (TINY_RIG, 1 spp)."""
    def build(d: Path) -> None:
        from experiments.cli_main import main
        rc = main(["render", "--rig", str(d / "rig.toml"), "--translations", str(n),
                   "--spp", "1", "--no-cache", "--quiet", "--out", str(d / "out")])
        assert rc == 0, "the fixture render failed"
    return build


def _rendered(n: int):
    """A ``check``: ``{d}/out`` holds exactly the images of ``n`` translations, both cameras."""
    def check(d: Path) -> str | None:
        got = sorted(p.name for p in (d / "out").glob("cam*_t*.png"))
        want = [f"cam{k}_t{t:02d}.png" for k in (1, 2) for t in range(n)]
        return None if got == want else f"images {got}, expected {want}"
    return check


# --------------------------------------------------------------------------- the table

CASES: list[Case] = [
    # ---- the command line itself
    Case("no verb", (), phrase="required", verb=""),
    Case("unknown verb", ("frobnicate",), phrase="invalid choice", verb=""),

    # ---- calibrate: the observations CSV
    Case("calibrate: missing CSV", ("calibrate", *OBS), phrase=r"no such file.*obs\.csv"),
    Case("calibrate: empty CSV", ("calibrate", *OBS), (text("obs.csv", ""),), phrase="empty"),
    Case("calibrate: header-only CSV", ("calibrate", *OBS),
         (text("obs.csv", "camera,X_w,Y_w,u\n"),), phrase=r"obs\.csv", rule="message"),
    Case("calibrate: malformed CSV", ("calibrate", *OBS),
         (text("obs.csv", 'camera,X_w,Y_w,u\n1,2,3,4\n1,2,"3\n'),), phrase="malformed CSV"),
    Case("calibrate: binary file", ("calibrate", *OBS),
         (text("obs.csv", b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x01" * 8),), phrase=r"obs\.csv"),
    Case("calibrate: OBS.csv is a folder", ("calibrate", *OBS), (folder("obs.csv"),),
         phrase=r"obs\.csv"),
    Case("calibrate: semicolon-separated CSV", ("calibrate", *OBS),
         (text("obs.csv", _good_obs_csv().replace(",", ";")),), phrase="lack column"),
    Case("calibrate: UTF-8 byte-order mark (accepted)", ("calibrate", *OBS),
         (lambda d: (d / "obs.csv").write_bytes(b"\xef\xbb\xbf" + _good_obs_csv().encode()),),
         exit=0, phrase="RMS"),
    Case("calibrate: CRLF line ends (accepted)", ("calibrate", *OBS),
         (text("obs.csv", _good_obs_csv().replace("\n", "\r\n")),), exit=0, phrase="RMS"),
    Case("calibrate: extra column (accepted)", ("calibrate", *OBS),
         (obs(edit=lambda df: df.assign(note="x")),), exit=0, phrase="RMS"),
    Case("calibrate: missing column u", ("calibrate", *OBS),
         (obs(edit=lambda df: df.drop(columns="u")),), phrase="lack column"),
    Case("calibrate: misnamed column", ("calibrate", *OBS),
         (obs(edit=lambda df: df.rename(columns={"X_w": "x_w"})),), phrase="did you mean"),
    Case("calibrate: two u columns", ("calibrate", *OBS), (_two_u_columns,),
         phrase=r"\bu\b.*(duplicate|twice|more than once)|(duplicate|twice|more than once).*\bu\b",
         rule="message"),
    Case("calibrate: non-numeric value", ("calibrate", *OBS), (obs(edit=_set(3, "u", "abc")),),
         phrase=r"obs\.csv line 5"),
    Case("calibrate: NaN", ("calibrate", *OBS), (obs(edit=_set(5, "Y_w", np.nan)),),
         phrase="non-finite"),
    Case("calibrate: inf", ("calibrate", *OBS), (obs(edit=_set(7, "X_w", np.inf)),),
         phrase="non-finite"),
    Case("calibrate: coordinate 1e308", ("calibrate", *OBS), (obs(edit=_set(4, "X_w", 1e308)),),
         phrase="coordinate out of range", rule="message"),
    Case("calibrate: camera id 3", ("calibrate", *OBS), (obs(edit=_set(2, "camera", 3)),),
         phrase="camera id must be 1 or 2"),
    Case("calibrate: camera id 1.5", ("calibrate", *OBS), (obs(edit=_set(2, "camera", 1.5)),),
         phrase="camera id must be 1 or 2"),
    Case("calibrate: one camera only", ("calibrate", *OBS),
         (obs(edit=lambda df: df[df.camera == 1]),), phrase="no observations for camera 2"),
    Case("calibrate: too few points", ("calibrate", *OBS),
         (obs(edit=lambda df: df.groupby("camera").head(7)),), phrase="fewer than its 8"),
    Case("calibrate: single translation (degenerate target)", ("calibrate", *OBS),
         (obs(edit=lambda df: df[df.translation == 0]),), phrase="collinear|fewer than"),
    Case("calibrate: constant u", ("calibrate", *OBS),
         (obs(edit=lambda df: df.assign(u=df.u.where(df.camera == 1, 900.0))),),
         phrase="all u are equal"),
    Case("calibrate: duplicated point", ("calibrate", *OBS),
         (obs(edit=lambda df: __import__("pandas").concat([df, df.iloc[[4]]])),),
         phrase="duplicated point"),
    Case("calibrate: u off the sensor", ("calibrate", *OBS),
         (obs(edit=lambda df: df.assign(u=df.u * 3)),), phrase="off the sensor"),
    Case("calibrate: missing rod (a row dropped)", ("calibrate", *OBS),
         (obs(edit=lambda df: df.drop(index=[3]).reset_index(drop=True)),), exit=0,
         phrase="RMS"),
    Case("calibrate: fractional translation number", ("calibrate", *OBS),
         (obs(edit=_set(3, "translation", 1.5)),), phrase="translation", rule="message"),
    Case("calibrate: distortion not invertible", ("calibrate", *OBS),
         (_noninvertible_obs,), phrase="not invertible"),
    Case("calibrate: --sigma-px negative", ("calibrate", *OBS, "--sigma-px", "-1"), (obs(),),
         phrase="sigma"),
    Case("calibrate: --sigma-px nan", ("calibrate", *OBS, "--sigma-px", "nan"), (obs(),),
         phrase="sigma"),
    Case("calibrate: --sigma-px abc", ("calibrate", *OBS, "--sigma-px", "abc"), (obs(),),
         phrase="invalid float"),
    Case("calibrate: --method foo", ("calibrate", *OBS, "--method", "foo"), (obs(),),
         phrase="invalid choice"),
    # --estimate-placement (issue 15, calib.placement_fit)
    Case("calibrate: --estimate-placement (accepted)", ("calibrate", *OBS, "--estimate-placement"),
         (obs(),), exit=0, phrase="off where the map says"),
    Case("calibrate: --placement-sigma-mm 0",
         ("calibrate", *OBS, "--estimate-placement", "--placement-sigma-mm", "0"), (obs(),),
         phrase=r"--placement-sigma-mm must be finite and > 0 mm, got '0'", rule="argument"),
    Case("calibrate: --placement-sigma-mm negative",
         ("calibrate", *OBS, "--estimate-placement", "--placement-sigma-mm", "-0.5"), (obs(),),
         phrase=r"--placement-sigma-mm must be finite and > 0", rule="argument"),
    Case("calibrate: --placement-sigma-mm nan",
         ("calibrate", *OBS, "--estimate-placement", "--placement-sigma-mm", "nan"), (obs(),),
         phrase=r"--placement-sigma-mm must be finite", rule="argument"),
    Case("calibrate: --placement-sigma-mm abc",
         ("calibrate", *OBS, "--estimate-placement", "--placement-sigma-mm", "abc"), (obs(),),
         phrase=r"--placement-sigma-mm must be a number of mm, got 'abc'", rule="argument"),
    Case("calibrate: --placement-sigma-mm auto (accepted)",
         ("calibrate", *OBS, "--estimate-placement", "--placement-sigma-mm", "auto"), (obs(),),
         exit=0, phrase="placement scatter estimated from the data"),
    Case("calibrate: --placement-sigma-mm automatic",
         ("calibrate", *OBS, "--estimate-placement", "--placement-sigma-mm", "automatic"),
         (obs(),), phrase=r"--placement-sigma-mm must be a number of mm, got 'automatic' "
         r"\(or 'auto'", rule="argument"),
    Case("calibrate: --placement-sigma-mm empty",
         ("calibrate", *OBS, "--estimate-placement", "--placement-sigma-mm", ""), (obs(),),
         phrase=r"--placement-sigma-mm must be a number of mm, got ''", rule="argument"),
    Case("calibrate: --placement-sigma-mm inf",
         ("calibrate", *OBS, "--estimate-placement", "--placement-sigma-mm", "inf"), (obs(),),
         phrase=r"--placement-sigma-mm must be finite and > 0 mm, got 'inf'", rule="argument"),
    Case("calibrate: --rod-sigma-mm auto (not estimated)",
         ("calibrate", *OBS, "--estimate-placement", "--rod-sigma-mm", "auto"), (obs(),),
         phrase=r"--rod-sigma-mm must be a number of mm, got 'auto'", rule="argument"),
    Case("calibrate: --placement-sigma-mm auto without --estimate-placement",
         ("calibrate", *OBS, "--placement-sigma-mm", "auto"), (obs(),),
         phrase="only used with --estimate-placement", rule="argument"),
    Case("crossval: --placement-sigma-mm automatic",
         ("crossval", "{d}/obs.csv", "--estimate-placement", "--placement-sigma-mm", "automatic",
          "--out", "{d}/cv"), (obs(),),
         phrase=r"--placement-sigma-mm must be a number of mm, got 'automatic'", rule="argument"),
    Case("calibrate: --rod-sigma-mm 0",
         ("calibrate", *OBS, "--estimate-placement", "--rod-sigma-mm", "0"), (obs(),),
         phrase=r"--rod-sigma-mm must be finite and > 0", rule="argument"),
    Case("calibrate: --placement-sigma-mm without --estimate-placement",
         ("calibrate", *OBS, "--placement-sigma-mm", "0.3"), (obs(),),
         phrase="only used with --estimate-placement", rule="argument"),
    Case("calibrate: --estimate-placement --method ma2014",
         ("calibrate", *OBS, "--estimate-placement", "--method", "ma2014"), (obs(),),
         phrase="applies to method wang2022 only.*ma2014.*no rigid target", rule="argument"),
    Case("calibrate: --estimate-placement, no translation column",
         ("calibrate", *OBS, "--estimate-placement"),
         (obs(edit=lambda df: df.drop(columns="translation")),),
         phrase="needs a 'translation' column"),
    Case("calibrate: --estimate-placement, a translation with one rod",
         ("calibrate", *OBS, "--estimate-placement"),
         (obs(edit=lambda df: df[~((df["translation"] == 3) & (df["rod"] > 0))]),),
         phrase="translation 3 has 1 rod.*needs at least 2"),
    Case("calibrate: --out missing", ("calibrate", "{d}/obs.csv"), (obs(),), phrase="--out"),
    Case("calibrate: --out folder does not exist",
         ("calibrate", "{d}/obs.csv", "--out", "{d}/nowhere/model.json"), (obs(),),
         phrase=r"{d}/nowhere/model\.json", rule="message"),
    Case("calibrate: --out is a folder", ("calibrate", "{d}/obs.csv", "--out", "{d}/m"),
         (obs(), folder("m")), phrase=r"{d}/m\b", rule="message"),
    Case("calibrate: --out = the CSV", ("calibrate", "{d}/obs.csv", "--out", "{d}/obs.csv"),
         (obs(),), phrase=r"obs\.csv", rule="no-overwrite"),
    Case("calibrate: --out = the CSV by another spelling",
         ("calibrate", "{d}/obs.csv", "--out", "{d}/sub/../obs.csv"), (obs(), folder("sub")),
         phrase=r"obs\.csv", rule="no-overwrite"),
    Case("calibrate: --out = a symlink to the CSV",
         ("calibrate", "{d}/obs.csv", "--out", "{d}/link.csv"),
         (obs(), symlink("link.csv", "obs.csv")), phrase=r"obs\.csv|link\.csv",
         rule="no-overwrite"),
    Case("calibrate: --out = a hard link to the CSV",
         ("calibrate", "{d}/obs.csv", "--out", "{d}/hard.csv"),
         (obs(), hardlink("hard.csv", "obs.csv")), phrase=r"obs\.csv|hard\.csv",
         rule="no-overwrite"),
    Case("calibrate: output honours the umask", ("calibrate", *OBS), (obs(),), exit=0,
         phrase="wrote", umask_out="model.json", rule="message"),

    # ---- measure: the model file
    Case("measure: missing model", MEASURE, (pairs(),), phrase=r"model\.json"),
    Case("measure: empty model", MEASURE, (text("model.json", ""), pairs()),
         phrase=r"model\.json"),
    Case("measure: truncated model", MEASURE,
         (lambda d: (d / "model.json").write_text(_good_model_json()[:300]), pairs()),
         phrase=r"model\.json"),
    Case("measure: binary model", MEASURE, (text("model.json", b"\x00\xff\xfe" * 20), pairs()),
         phrase=r"model\.json"),
    Case("measure: model JSON not an object", MEASURE, (text("model.json", "[1, 2]"), pairs()),
         phrase=r"model\.json"),
    Case("measure: model is an observations CSV", MEASURE,
         (obs("model.json"), pairs()), phrase=r"model\.json"),
    Case("measure: model version 9", MEASURE,
         (model(edit=_model_set("format", {"name": "linescan-stereo-model", "version": 9})),
          pairs()), phrase="version is 9"),
    Case("measure: model of another format", MEASURE,
         (model(edit=_model_set("format", {"name": "something-else", "version": 1})), pairs()),
         phrase="something-else|format"),
    Case("measure: model method 'foo'", MEASURE, (model(edit=_model_set("method", "foo")), pairs()),
         phrase="unknown method 'foo'", rule="message"),
    Case("measure: model parameter NaN", MEASURE,
         (model(edit=_cam_set(0, "alpha_px", float("nan"))), pairs()),
         phrase="alpha_px|NaN|non-finite"),
    Case("measure: model parameter a string", MEASURE,
         (model(edit=_cam_set(0, "alpha_px", "big")), pairs()), phrase="alpha_px"),
    Case("measure: model camera 2 missing", MEASURE,
         (model(edit=lambda doc: {**doc, "cameras": doc["cameras"][:1]}), pairs()),
         phrase="camera"),
    Case("measure: model camera ids 1, 1", MEASURE,
         (model(edit=lambda doc: {**doc, "cameras": [doc["cameras"][0]] * 2}), pairs()),
         phrase=r"ids \[1, 2\]"),
    Case("measure: model covariance wrong size", MEASURE,
         (model(edit=lambda doc: (doc["cameras"][0]["covariance"].update(matrix=[[1.0]]), doc)[1]),
          pairs()), phrase="covariance"),
    # ---- measure: the pairs file
    Case("measure: missing pairs", MEASURE, (model(),), phrase=r"pairs\.csv"),
    Case("measure: header-only pairs", MEASURE, (model(), pairs("u1,u2\n")),
         phrase=r"pairs\.csv", rule="message"),
    Case("measure: empty pairs file", MEASURE, (model(), pairs("")), phrase=r"pairs\.csv"),
    Case("measure: pairs missing u2", MEASURE, (model(), pairs("u1,v2\n1000,1000\n")),
         phrase="missing column"),
    Case("measure: pairs non-numeric", MEASURE, (model(), pairs("u1,u2\n1000,1000\n1000,abc\n")),
         phrase=r"pairs\.csv line 3"),
    Case("measure: pairs NaN", MEASURE, (model(), pairs("u1,u2\n1000,1000\nnan,1000\n")),
         phrase=r"pairs\.csv.*line 3", rule="message"),
    Case("measure: pair off the sensor", MEASURE, (model(), pairs("u1,u2\n1000,1000\n5000,1000\n")),
         phrase=r"pairs\.csv.*line 3", rule="message"),
    Case("measure: pair 1e308", MEASURE, (model(), pairs("u1,u2\n1e308,1000\n")),
         phrase=r"pairs\.csv.*line 2", rule="message"),
    Case("measure: pairs already have X_w", MEASURE, (model(), pairs("u1,u2,X_w\n1000,1000,3\n")),
         phrase="already has output column"),
    Case("measure: two u1 columns", MEASURE, (model(), pairs("u1,u2,u1\n1000,1000,900\n")),
         phrase=r"u1.*(duplicate|twice|more than once)|(duplicate|twice|more than once).*u1",
         rule="message"),
    Case("measure: --invalid bogus", (*MEASURE, "--invalid", "bogus"), (model(), pairs()),
         phrase="invalid choice"),
    Case("measure: --sigma-px negative", (*MEASURE, "--sigma-px", "-1"), (model(), pairs()),
         phrase="sigma"),
    Case("measure: --out folder does not exist",
         ("measure", "{d}/model.json", "{d}/pairs.csv", "--out", "{d}/nowhere/p.csv"),
         (model(), pairs()), phrase=r"{d}/nowhere/p\.csv", rule="message"),
    Case("measure: --out is a folder",
         ("measure", "{d}/model.json", "{d}/pairs.csv", "--out", "{d}/p"),
         (model(), pairs(), folder("p")), phrase=r"{d}/p\b", rule="message"),
    Case("measure: --out = the model", ("measure", "{d}/model.json", "{d}/pairs.csv", "--out",
                                        "{d}/model.json"), (model(), pairs()),
         phrase=r"model\.json", rule="no-overwrite"),
    Case("measure: --out = the pairs", ("measure", "{d}/model.json", "{d}/pairs.csv", "--out",
                                        "{d}/./pairs.csv"), (model(), pairs()),
         phrase=r"pairs\.csv", rule="no-overwrite"),

    # ---- detect: the image folder
    Case("detect: no such folder", DETECT, phrase="no such directory"),
    Case("detect: DIR is a file", DETECT, (text("d", "a file\n"),),
         phrase="no such directory|not a directory"),
    Case("detect: empty targets.csv", DETECT, (detect_dir(mutate=_put("targets.csv", "")),),
         phrase=r"targets\.csv"),
    Case("detect: no targets.csv", DETECT, (detect_dir(mutate=_unlink("targets.csv")),),
         phrase=r"targets\.csv"),
    Case("detect: targets.csv bad column", DETECT,
         (detect_dir(mutate=_put("targets.csv", "translation,rod,X,Y_w\n0,0,1,2\n")),),
         phrase="missing column"),
    Case("detect: targets.csv non-numeric", DETECT,
         (detect_dir(mutate=_targets_edit(lambda t: t.astype({"X_w": object}).assign(
             X_w=lambda f: f.X_w.where(f.index != 3, "abc")))),), phrase=r"targets\.csv line 5"),
    Case("detect: targets.csv duplicated rod", DETECT,
         (detect_dir(mutate=_targets_edit(lambda t: __import__("pandas").concat(
             [t, t.iloc[[2]]]))),), phrase="duplicated"),
    Case("detect: targets.csv fractional translation", DETECT,
         (detect_dir(mutate=_targets_edit(lambda t: t.assign(
             translation=t.translation.where(t.index != 3, 0.5)))),), phrase="integer"),
    Case("detect: targets.csv header only", DETECT,
         (detect_dir(mutate=_put("targets.csv", "translation,rod,X_w,Y_w\n")),),
         phrase=r"targets\.csv"),
    Case("detect: missing image", DETECT, (detect_dir(mutate=_unlink("cam2_t01.png")),),
         phrase="missing image cam2_t01"),
    Case("detect: corrupt image", DETECT,
         (detect_dir(mutate=_put("cam2_t00.png", b"\x89PNG\r\n\x1a\n garbage")),),
         phrase="cam2_t00.png"),
    Case("detect: empty image file", DETECT, (detect_dir(mutate=_put("cam1_t01.png", b"")),),
         phrase="cam1_t01.png"),
    Case("detect: not an image", DETECT, (detect_dir(mutate=_put("cam1_t01.png", "hello\n")),),
         phrase="cam1_t01.png"),
    Case("detect: truncated PNG", DETECT,
         (detect_dir(mutate=_truncate("cam1_t00.png")),), phrase="cam1_t00.png"),
    Case("detect: truncated TIFF", DETECT,
         (detect_dir(ext="tif", mutate=_truncate("cam1_t00.tif")),), phrase="cam1_t00.tif"),
    Case("detect: image 2 px wide", DETECT,
         (detect_dir(mutate=_write_png("cam1_t00.png", _narrow)),),
         phrase="cam1_t00.png"),
    Case("detect: image width differs from rig.json", DETECT,
         (detect_dir(mutate=_write_png("cam1_t00.png", _wide)),), phrase="1024 px wide"),
    Case("detect: camera 3 image", DETECT,
         (detect_dir(mutate=_copy("cam1_t00.png", "cam3_t00.png")),),
         phrase="cameras are 1 and 2"),
    Case("detect: translation not in targets.csv", DETECT,
         (detect_dir(mutate=_copy("cam1_t00.png", "cam1_t09.png")),), phrase="translation 9"),
    Case("detect: two images for one view", DETECT,
         (detect_dir(mutate=_copy("cam1_t00.png", "cam1_t00.tif")),), phrase="two images"),
    Case("detect: no images", DETECT,
         (detect_dir(mutate=lambda f: [p.unlink() for p in f.glob("cam*.png")]),),
         phrase="no line images"),
    Case("detect: no rig.json, no --orientation", DETECT, (detect_dir(rig=False),),
         phrase="orientation"),
    Case("detect: corrupt rig.json", DETECT, (detect_dir(mutate=_put("rig.json", "{not json")),),
         phrase=r"rig\.json"),
    Case("detect: --orientation 1:+2", (*DETECT, "--orientation", "1:+2"), (detect_dir(),),
         phrase="--orientation"),
    Case("detect: --estimator bogus", (*DETECT, "--estimator", "bogus"), (detect_dir(),),
         phrase="invalid choice"),
    Case("detect: --saturation-level -5", (*DETECT, "--saturation-level", "-5"), (detect_dir(),),
         phrase="saturation level"),
    Case("detect: --saturation-level nan", (*DETECT, "--saturation-level", "nan"), (detect_dir(),),
         phrase="saturation"),
    Case("detect: --rod-diameter-mm -10", (*DETECT, "--rod-diameter-mm", "-10"), (detect_dir(),),
         phrase="rod.diameter", rule="other"),
    Case("detect: impossible detector parameter",
         (*DETECT, "--detector", "min_separation_px=-1"), (detect_dir(),),
         phrase=r"detector parameter min_separation_px must be .*-1", rule="argument"),
    Case("detect: detector window margin not an integer",
         (*DETECT, "--detector", "window_margin_px=2.5"), (detect_dir(),),
         phrase=r"window_margin_px must be an integer", rule="argument"),
    Case("detect: matching stretch out of range",
         (*DETECT, "--detector", "match_max_scale=0.9"), (detect_dir(),),
         phrase=r"detector parameter match_max_scale must be .*\[0, 0\.5\].*0\.9", rule="argument"),
    Case("detect: matching candidates zero",
         (*DETECT, "--detector", "match_candidates=0"), (detect_dir(),),
         phrase=r"detector parameter match_candidates must be an integer >= 1, got 0",
         rule="argument"),
    Case("detect: unknown detector parameter", (*DETECT, "--detector", "min_sep_px=8"),
         (detect_dir(),), phrase=r"unknown detector parameter.*min_sep_px", rule="argument"),
    Case("detect: --detector item without a value", (*DETECT, "--detector", "min_snr"),
         (detect_dir(),), phrase=r"--detector: expected NAME=VALUE.*'min_snr'", rule="argument"),
    Case("detect: --detector value not a number", (*DETECT, "--detector", "min_snr=six"),
         (detect_dir(),), phrase=r"min_snr must be a number.*'six'", rule="argument"),
    Case("detect: --out folder does not exist",
         ("detect", "{d}/d", "--out", "{d}/nowhere/obs.csv"), (detect_dir(),),
         phrase="does not exist"),
    Case("detect: --out is a folder", ("detect", "{d}/d", "--out", "{d}/o"),
         (detect_dir(), folder("o")), phrase=r"{d}/o\b", rule="message"),
    Case("detect: saturated image", DETECT,
         (detect_dir(mutate=_write_png("cam1_t00.png", _flat_sat)),), exit=0,
         phrase=r"cam1_t00\.png[^\n]*saturated", allow_new=("obs.csv",), rule="message"),
    Case("detect: all images saturated", DETECT,
         (detect_dir(mutate=lambda f: [_write_png(p.name, _flat_sat)(f)
                                       for p in f.glob("cam*.png")]),),
         phrase="saturated", rule="message"),
    Case("detect: corrupt manifest.json", DETECT,
         (detect_dir(mutate=_put("manifest.json", "{corrupt")),), phrase=r"manifest\.json",
         rule="corrupt-file"),
    Case("detect: manifest.json without a sensor block ({})", DETECT,
         (detect_dir(mutate=_put("manifest.json", "{}")),),
         phrase=r"manifest\.json: no rig\.sensor table", rule="corrupt-file"),
    Case("detect: manifest.json bit_depth a string", DETECT,
         (detect_dir(mutate=_put("manifest.json", _manifest_sensor(bit_depth="12"))),),
         phrase=r"manifest\.json: rig\.sensor\.bit_depth must be an integer, got '12'",
         rule="corrupt-file"),
    Case("detect: manifest.json sensor without full_well_e", DETECT,
         (detect_dir(mutate=_put("manifest.json", _manifest_sensor(full_well_e=None))),),
         phrase=r"manifest\.json: missing key rig\.sensor\.full_well_e", rule="corrupt-file"),
    Case("detect: rods clipped at the full well, below the ADC top", DETECT,
         (detect_dir(mutate=_all(_put("manifest.json", _manifest_sensor()),
                                 _write_png("cam1_t00.png", _full_well_clipped))),), exit=0,
         phrase=r"(?s)clipping level 3956\.2 DN \(full well.*cam1_t00\.png rod 0: saturated",
         allow_new=("obs.csv",), rule="message"),
    Case("detect: --out = targets.csv", ("detect", "{d}/d", "--out", "{d}/d/targets.csv"),
         (detect_dir(),), phrase=r"targets\.csv", rule="no-overwrite"),
    Case("detect: --out = an image", ("detect", "{d}/d", "--out", "{d}/d/cam1_t00.png"),
         (detect_dir(),), phrase=r"cam1_t00\.png", rule="no-overwrite"),
    Case("detect: --out = --report", (*DETECT, "--report", "{d}/obs.csv"), (detect_dir(),),
         phrase=r"obs\.csv|--report", rule="no-overwrite"),
    Case("detect: --report = targets.csv", (*DETECT, "--report", "{d}/d/targets.csv"),
         (detect_dir(),), phrase=r"targets\.csv", rule="no-overwrite"),

    # ---- render: rig files and parameters (refused before any rendering)
    Case("render: --rig missing", ("render", "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         phrase="cannot read"),
    Case("render: --rig malformed TOML", ("render", "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", "[sensor\nrows = 3\n"),), phrase="malformed TOML"),
    Case("render: --rig binary", ("render", "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", b"\xff\xfe\x00rows"),), phrase="malformed TOML"),
    Case("render: --rig unknown key", ("render", "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", "[sensor]\nfoo = 1\n"),), phrase="foo"),
    Case("render: --rig no rods", ("render", "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", "[target]\nrods = 0\n"),), phrase="target.rods"),
    Case("render: --rig fractional translations",
         ("render", "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", "[target]\ntranslations = 2.5\n"),), phrase="target.translations"),
    Case("render: --rig unknown rod surface", ("render", "--rig", "{d}/rig.toml", "--out",
                                                "{d}/out"),
         (text("rig.toml", "[target]\nrod_surface = \"glass\"\n"),),
         phrase="target.rod_surface"),
    Case("render: --rig rod roughness 0", ("render", "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", "[target]\nrod_surface = \"plastic\"\nrod_roughness = 0\n"),),
         phrase="target.rod_roughness"),
    Case("render: --rig rod roughness > 1", ("render", "--rig", "{d}/rig.toml", "--out",
                                             "{d}/out"),
         (text("rig.toml", "[target]\nrod_surface = \"metal\"\nrod_roughness = 1.5\n"
               "rod_eta = [2.9, 2.9, 2.9]\nrod_k = [3.0, 3.0, 3.0]\n"),),
         phrase="target.rod_roughness"),
    Case("render: --rig metal rod without index", ("render", "--rig", "{d}/rig.toml", "--out",
                                                   "{d}/out"),
         (text("rig.toml", "[target]\nrod_surface = \"metal\"\n"),), phrase="target.rod_eta"),
    Case("calibrate --correct-bias: metal rod without index", CAL_BC,
         (obs(), text("rig.toml", "[target]\nrod_surface = \"metal\"\n")),
         phrase="target.rod_eta"),
    Case("render: --rig unknown laser profile", ("render", "--rig", "{d}/rig.toml", "--out",
                                                 "{d}/out"),
         (text("rig.toml", "[[lasers]]\nid = 1\nprofile = \"tophat\"\n"),),
         phrase="profile must be one of flat, gaussian"),
    Case("render: --rig camera 3", ("render", "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", "[[cameras]]\nid = 3\nk1 = 0\n"),), phrase="cameras.id"),
    Case("render: --rig speckle without an f-number",
         ("render", "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", "[optics]\nspeckle = true\n"),), phrase=r"optics\.f_number"),
    Case("render: --rig f-number below 0.5",
         ("render", "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", "[optics]\nf_number = 0.3\n"),), phrase=r"optics\.f_number"),
    Case("render: --rig lens not invertible",
         ("render", "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", "[[cameras]]\nid = 2\nk2 = -3.0\n"),), phrase="not invertible"),
    # ---- render: [tolerances] (calib.tolerances; the key is named)
    Case("render: negative tolerance", ("render", "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", "[tolerances]\nrod_position_mm = -0.1\n"),),
         phrase=r"tolerances\.rod_position_mm must be >= 0"),
    Case("render: unknown tolerance", ("render", "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", "[tolerances]\nrod_wobble_mm = 0.1\n"),),
         phrase=r"unknown key 'tolerances\.rod_wobble_mm'"),
    Case("render: tolerance puts a rod into its neighbour",
         ("render", "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", "[tolerances]\nrod_position_mm = 11.0\n"),),
         phrase=r"tolerances\.rod_position_mm .*into its neighbour"),
    Case("render: tolerance puts a rod off the plate",
         ("render", "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", "[tolerances]\nmap_placement_mm = 70.0\n"),),
         phrase=r"tolerances\.map_placement_mm .*off the plate"),
    Case("render: print distortion without a wavelength",
         ("render", "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", "[tolerances]\nmap_distortion_mm = 0.1\n"),),
         phrase=r"tolerances\.map_distortion_wavelength_mm"),
    Case("budget: a rig without tolerances", ("budget", "--out", "{d}/out"),
         phrase=r"no \[tolerances\] set"),
    Case("budget: a negative tolerance", ("budget", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", "[tolerances]\nplate_bow_mm = -1\n"),),
         phrase=r"tolerances\.plate_bow_mm"),
    Case("budget: --rendered without a source that acts through light",
         ("budget", "{d}/rig.toml", "--rendered", "--out", "{d}/out"),
         (text("rig.toml", "[tolerances]\nmap_placement_mm = 0.2\n"),),
         phrase=r"--rendered: none of the sources that act through light", rule="argument"),
    Case("budget: --spp without --rendered", ("budget", "{d}/rig.toml", "--spp", "8", "--out",
                                              "{d}/out"),
         (text("rig.toml", "[tolerances]\nrod_tilt_deg = 0.08\n"),),
         phrase=r"--rendered-trials and --spp are only used with --rendered", rule="argument"),
    Case("budget: --rendered-trials 0", ("budget", "{d}/rig.toml", "--rendered",
                                         "--rendered-trials", "0", "--out", "{d}/out"),
         (text("rig.toml", "[tolerances]\nrod_tilt_deg = 0.08\n"),), phrase="--rendered-trials",
         rule="argument"),
    Case("report: budget config with an unknown rendered key",
         ("report", "{d}/eb.toml", "--reports", "{d}/out"),
         (text("eb.toml", 'kind = "budget"\n[rendered]\nspp = 8\nbogus = 1\n'),),
         phrase=r"rendered: unknown key 'bogus'"),
    Case("report: budget config with a speckle stop below f/0.5",
         ("report", "{d}/eb.toml", "--reports", "{d}/out"),
         (text("eb.toml", 'kind = "budget"\n[rendered]\nf_number = 0.3\n'),),
         phrase=r"rendered\.f_number must be 0 \(no speckle\) or >= 0\.5"),
    Case("budget: --trials 0", ("budget", "{d}/rig.toml", "--trials", "0", "--out", "{d}/out"),
         (text("rig.toml", "[tolerances]\nplate_bow_mm = 0.1\n"),), phrase="--trials"),
    Case("report: paper-fit config with an unknown key",
         ("report", "{d}/pf.toml", "--reports", "{d}/out"),
         (text("pf.toml", 'kind = "paper_fit"\nbogus = 1\n'),), phrase=r"unknown key 'bogus'"),
    Case("report: paper-fit config without a reference level",
         ("report", "{d}/pf.toml", "--reports", "{d}/out"),
         (text("pf.toml", 'kind = "paper_fit"\n[reference]\nsigma_px = 0.4\n'),),
         phrase=r"reference: needs exactly sigma_px, rod_position_mm"),
    Case("render: --rig is a folder", ("render", "--rig", "{d}/r", "--out", "{d}/out"),
         (folder("r"),), phrase="cannot read"),
    Case("render: --translations 0", ("render", "--translations", "0", "--out", "{d}/out"),
         phrase="--translations"),
    Case("render: --translations abc", ("render", "--translations", "abc", "--out", "{d}/out"),
         phrase="--translations"),
    Case("render: --spp 0", ("render", "--spp", "0", "--out", "{d}/out"), phrase="--spp"),
    Case("render: --seed -1", ("render", "--seed", "-1", "--out", "{d}/out"), phrase="--seed"),
    Case("render: --integrator bogus", ("render", "--integrator", "bogus", "--out", "{d}/out"),
         phrase="invalid choice"),
    Case("render: --out missing", ("render",), phrase="--out"),
    Case("render: --out is a file", ("render", *RENDER_FAST, "--out", "{d}/out"),
         (text("out", "a file\n"),), phrase="out"),
    Case("render: --variant bogus",
         ("render", *RENDER_FAST, "--variant", "bogus", "--out", "{d}/out"),
         phrase="bogus", rule="other"),
    Case("render: non-empty foreign --out folder",
         ("render", *RENDER_FAST, "--out", "{d}/out"), (text("out/notes.txt", "mine\n"),),
         phrase="--overwrite", render=True, rule="render-folder"),
    Case("render: --variant scalar_rgb (the documented fallback)",
         ("render", *RENDER_FAST, "--rig", "{d}/rig.toml", "--variant", "scalar_rgb",
          "--out", "{d}/out"), (text("rig.toml", TINY_RIG),), exit=0, render=True,
         check=_rendered(1), rule="scalar-variant",
         mode="subprocess"),  # the variant is process-wide
    Case("render: re-render with fewer translations",
         ("render", *RENDER_FAST, "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", TINY_RIG), _prior_render(2)), exit=0, render=True,
         check=_rendered(1), may_change=("out/*",), rule="render-folder"),

    # ---- one rig reader: --rig of calibrate/crossval/plan refuses what render refuses
    Case("calibrate --correct-bias: --rig with two lasers of one id",
         CAL_BC,
         (obs(), text("rig.toml", "[[lasers]]\nid = 1\npower = 0.5\n[[lasers]]\nid = 1\n"
                                  "power = 2.0\n")),
         phrase=r"two \[\[lasers\]\] entries with id = 1", rule="other"),
    Case("calibrate --correct-bias: --rig with a misspelt laser key",
         CAL_BC,
         (obs(), text("rig.toml", "[[lasers]]\nid = 1\npositon_mm = [0.0, 0.0, 0.0]\n")),
         phrase=r"unknown key 'lasers\[1\]\.positon_mm'", rule="other"),
    Case("calibrate --correct-bias: --rig rod diameter render refuses",
         CAL_BC,
         (obs(), text("rig.toml", "[target]\nrod_diameter_mm = 1000.0\n")),
         phrase=r"target\.rod_diameter_mm .* must be < spacing_mm", rule="other"),
    Case("calibrate --correct-bias: --rig a JSON that holds no rig",
         ("calibrate", "{d}/obs.csv", "--correct-bias", "--rig", "{d}/model.json",
          "--out", "{d}/m.json"),
         (obs(), text("model.json", '{"format": {"name": "x"}}\n')),
         phrase=r"no rig in it", rule="other"),
    Case("calibrate --correct-bias: --rig a render whose known_rig is not a table",
         ("calibrate", "{d}/obs.csv", "--correct-bias", "--rig", "{d}/r",
          "--out", "{d}/m.json"),
         (obs(), text("r/manifest.json", json.dumps({"generator": "linescan render",
                                                     "rig": {}, "known_rig": [1, 2]}))),
         phrase=r"manifest\.json: known_rig must be a rig table", rule="corrupt-file"),
    Case("calibrate --correct-bias: --rig one laser only (accepted, merged)",
         CAL_BC,
         (obs(), text("rig.toml", "[[lasers]]\nid = 1\nposition_mm = [-1300.0, -520.0, 0.0]\n")),
         exit=0, phrase=r"bias correction: converged", rule="other"),
    Case("calibrate --correct-bias: --targets of another layout",
         (*CAL_BC, "--targets", "{d}/targets.csv"),
         (obs(), targets_csv(dx_mm=2.0), text("rig.toml", "")),
         phrase=r"--targets: translation 0, rod 0 stands at \(-498, .* targets from another",
         rule="other"),
    Case("calibrate --correct-bias: --targets that match (accepted)",
         (*CAL_BC, "--targets", "{d}/targets.csv"),
         (obs(), targets_csv(), text("rig.toml", "")), exit=0,
         phrase=r"bias correction: converged", rule="other"),
    Case("calibrate --correct-bias: observations without translation (accepted, said)",
         CAL_BC,
         (obs(edit=lambda df: df.drop(columns=["translation", "rod"])), text("rig.toml", "")),
         exit=0,
         phrase=r"note: .*obs\.csv: no 'translation' column: every observation is corrected "
                r"as a rod standing alone", rule="other"),
    Case("crossval --correct-bias: --rig with two cameras of one id",
         ("crossval", "{d}/obs.csv", "--correct-bias", "--rig", "{d}/rig.toml",
          "--out", "{d}/cv"),
         (obs(), text("rig.toml", "[[cameras]]\nid = 2\ntx_mm = 0.0\n[[cameras]]\nid = 2\n")),
         phrase=r"two \[\[cameras\]\] entries with id = 2", rule="other"),
    Case("plan --score --reference FILE (accepted; was: internal error, array == 'zigzag')",
         ("plan", "--score", "--no-bias", "--reference", "{d}/ref.toml"),
         (text("ref.toml", "[target]\nplacement = [[-500.0, -400.0], [-200.0, 0.0], "
                           "[-500.0, 300.0]]\n"),),
         exit=0, phrase=r"the rig's placement: (no worse than|worse than) the ref\b", rule="other"),
    Case("plan: --rig with a laser behind the plate",
         ("plan", "--rig", "{d}/rig.toml", "--score", "--no-bias"),
         (text("rig.toml", "[[lasers]]\nid = 2\nposition_mm = [1275.0, -515.0, -80.0]\n"),),
         phrase=r"lasers\[2\] is behind the plate", rule="other"),

    # ---- issue 17: one output rule for every verb (calib.outputs), each input kept
    Case("plan: --out = --rig", ("plan", "--rig", "{d}/rig.toml", "--out", "{d}/rig.toml"),
         (text("rig.toml", TINY_RIG),), phrase=r"rig\.toml is the --rig file",
         rule="no-overwrite"),
    Case("plan --score: --out = --rig",
         ("plan", "--rig", "{d}/rig.toml", "--score", "--out", "{d}/rig.toml"),
         (text("rig.toml", TINY_RIG),), phrase=r"rig\.toml is the --rig file",
         rule="no-overwrite"),
    Case("plan: --out = --reference",
         ("plan", "--reference", "{d}/ref.toml", "--out", "{d}/ref.toml"),
         (text("ref.toml", "[target]\nplacement = [[0.0, 0.0]]\n"),),
         phrase=r"ref\.toml is the --reference file", rule="no-overwrite"),
    Case("plan: --out p.png (the figure would replace the placement)",
         ("plan", "--out", "{d}/p.png"), phrase=r"p\.png is the same file as --out",
         rule="no-overwrite"),
    Case("plan: --out's figure = --rig", ("plan", "--rig", "{d}/p.png", "--out", "{d}/p.toml"),
         (text("p.png", TINY_RIG),), phrase=r"figure .*p\.png is the --rig file",
         rule="no-overwrite"),
    Case("crossval: OBS.csv is --out's crossval_points.csv",
         ("crossval", "{d}/cv/crossval_points.csv", "--out", "{d}/cv"),
         (folder("cv"), obs("cv/crossval_points.csv")),
         phrase=r"crossval_points\.csv is the observations file", rule="no-overwrite"),
    Case("detect: --out = a render's truth.csv",
         ("detect", "{d}/out", "--out", "{d}/out/truth.csv"),
         (text("rig.toml", TINY_RIG), _prior_render(2)), render=True,
         phrase=r"truth\.csv is the render folder's truth\.csv", rule="no-overwrite"),
    Case("render: --rig = --out's rig.json",
         ("render", *RENDER_FAST, "--rig", "{d}/out/rig.json", "--out", "{d}/out"),
         (text("rig.toml", TINY_RIG), _prior_render(2)), render=True,
         phrase=r"rig\.json is the --rig file", rule="no-overwrite"),
    Case("render --overwrite: a folder of the user's own images",
         ("render", *RENDER_FAST, "--rig", "{d}/rig.toml", "--overwrite", "--out", "{d}/out"),
         (text("rig.toml", TINY_RIG), text("out/cam1_t00.png", b"the user's image"),
          text("out/cam2_t00.png", b"the user's image")),
         phrase=r"cam1_t00\.png.*--overwrite replaces only what a render wrote",
         rule="render-folder"),
    Case("render --overwrite: the user's other images kept",
         ("render", *RENDER_FAST, "--rig", "{d}/rig.toml", "--overwrite", "--out", "{d}/out"),
         (text("rig.toml", TINY_RIG), text("out/cam1_t05.png", b"the user's image"),
          text("out/cam2_t13.png", b"the user's image"), text("out/notes.txt", "mine\n")),
         exit=0, render=True, rule="render-folder",
         check=lambda d: None if (d / "out" / "cam1_t00.png").exists() else "not rendered"),
    Case("render: a re-render says what it removed",
         ("render", *RENDER_FAST, "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", TINY_RIG), _prior_render(2)), exit=0, render=True,
         phrase=r"removed 2 file\(s\) of the earlier render .*: cam1_t01\.png, cam2_t01\.png",
         check=_rendered(1), may_change=("out/*",), rule="render-folder"),
    Case("reproduce: rendered --trials 1 (was: 9 reports, then 'sigma_px must be finite')",
         ("reproduce", "--reports", "{d}/rep", "--data", "rendered", "--trials", "1",
          "--quiet"), phrase=r"--trials 1: rendered data need --trials >= 2", rule="argument"),
    Case("sweep: config = --out's sweep.json",
         ("sweep", "{d}/sw/sweep.json", "--out", "{d}/sw", "--data", "analytic", "--workers",
          "0", "--quiet"), (text("sw/sweep.json", SWEEP_OK),),
         phrase=r"sweep\.json is the config", rule="no-overwrite"),
    # ---- bounded work: every size argument has an upper bound, its reason in the message
    Case("plan: --starts 1000000", ("plan", "--starts", "1000000", "--out", "{d}/p.toml"),
         phrase=r"--starts: must be <= 64 \(each start is one search", rule="argument"),
    Case("plan: --translations 1000000",
         ("plan", "--translations", "1000000", "--out", "{d}/p.toml"),
         phrase=r"--translations: must be <= 100", rule="argument"),
    Case("plan: --maxiter 10000000", ("plan", "--maxiter", "10000000", "--out", "{d}/p.toml"),
         phrase=r"--maxiter: must be <= 5000", rule="argument"),
    Case("plan: --gap-px -5", ("plan", "--gap-px", "-5", "--out", "{d}/p.toml"),
         phrase=r"--gap-px: must be >= 0, got -5", rule="argument"),
    Case("plan: --gap-px nan", ("plan", "--gap-px", "nan", "--out", "{d}/p.toml"),
         phrase=r"--gap-px: must be a finite number", rule="message"),
    Case("plan: --sigma-px -1", ("plan", "--sigma-px", "-1", "--out", "{d}/p.toml"),
         phrase=r"--sigma-px: must be > 0, got -1", rule="argument"),
    Case("plan: --seed -1", ("plan", "--seed", "-1", "--out", "{d}/p.toml"),
         phrase=r"--seed: must be >= 0, got -1", rule="argument"),
    Case("crossval: --grid 2000 2000",
         ("crossval", "{d}/obs.csv", "--grid", "2000", "2000", "--out", "{d}/cv"), (obs(),),
         phrase=r"--grid: must be <= 201", rule="argument"),
    Case("crossval: --folds 100000",
         ("crossval", "{d}/obs.csv", "--folds", "100000", "--out", "{d}/cv"), (obs(),),
         phrase=r"--folds: must be <= 100", rule="argument"),
    Case("crossval: --sigma-px -1 (names the option)",
         ("crossval", "{d}/obs.csv", "--sigma-px", "-1", "--out", "{d}/cv"), (obs(),),
         phrase=r"--sigma-px -1: sigma_px must be finite and > 0", rule="message"),
    Case("render: --translations 1000000",
         ("render", "--translations", "1000000", "--out", "{d}/out"),
         phrase=r"--translations: must be <= 100", rule="argument"),
    Case("render: --rig translations 1000000",
         ("render", "--rig", "{d}/rig.toml", "--out", "{d}/out"),
         (text("rig.toml", "[target]\ntranslations = 1000000\n"),),
         phrase=r"target\.translations must be <= 100", rule="argument"),
    Case("render: --spp 10000000", ("render", "--spp", "10000000", "--out", "{d}/out"),
         phrase=r"--spp: must be <= 16384 \(render time", rule="argument"),
    Case("reproduce: --trials 10000000", (*REPRO[:-3], "--trials", "10000000", "--quiet"),
         phrase=r"--trials: must be <= 10000", rule="argument"),
    Case("reproduce: --workers 100000", (*REPRO, "--workers", "100000"),
         phrase=r"--workers: must be <= 256", rule="argument"),
    Case("sweep: --trials 10000000", (*SWEEP, "--trials", "10000000"), (sweep_cfg(),),
         phrase=r"--trials: must be <= 10000", rule="argument"),
    Case("sweep: config trials 10000000", SWEEP,
         (sweep_cfg(SWEEP_OK.replace("trials = 1", "trials = 10000000")),),
         phrase=r"trials must be <= 10000", rule="argument"),
    Case("sweep: config spp 10000000", SWEEP,
         (sweep_cfg(SWEEP_OK.replace("trials = 1", "trials = 1\nspp = 10000000")),),
         phrase=r"spp must be an integer in 1\.\.16384", rule="argument"),
    Case("sweep: --spp 10000000", (*SWEEP, "--spp", "10000000"), (sweep_cfg(),),
         phrase=r"--spp: must be <= 16384", rule="argument"),

    # ---- sweep: configs and arguments
    Case("sweep: config missing", SWEEP, phrase="cannot read"),
    Case("sweep: config is a folder", SWEEP, (folder("cfg.toml"),), phrase="cannot read"),
    Case("sweep: config malformed TOML", SWEEP, (sweep_cfg("name = ["),), phrase="malformed TOML"),
    Case("sweep: config unknown key", SWEEP, (sweep_cfg(SWEEP_OK + "bogus = 2\n"),),
         phrase="bogus"),
    Case("sweep: config without seed", SWEEP, (sweep_cfg(SWEEP_OK.replace("seed = 1\n", "")),),
         phrase="seed"),
    Case("sweep: config negative seed", SWEEP,
         (sweep_cfg(SWEEP_OK.replace("seed = 1\n", "seed = -5\n")),), phrase="seed"),
    Case("sweep: config empty values", SWEEP,
         (sweep_cfg(SWEEP_OK.replace("values = [0.1]", "values = []")),), phrase="non-empty list"),
    Case("sweep: config string values", SWEEP,
         (sweep_cfg(SWEEP_OK.replace("values = [0.1]", 'values = ["a"]')),), phrase="values"),
    Case("sweep: config reserved param", SWEEP,
         (sweep_cfg(SWEEP_OK.replace('"pixel_sigma_px"', '"trial"')),), phrase="reserved"),
    Case("sweep: config trials 0", SWEEP,
         (sweep_cfg(SWEEP_OK.replace("trials = 1", "trials = 0")),), phrase="trials"),
    Case("sweep: config \"$y\" typo", SWEEP,
         (sweep_cfg(_SWEEP_SET.format(param="n", values="[7, 9]", key="target.translations",
                                      value='"$y"')),), phrase=r"\$y", rule="argument"),
    Case("sweep: bad rig value at the 2nd point", SWEEP,
         (sweep_cfg(_SWEEP_SET.format(param="rods", values="[8, 0]", key="target.rods",
                                      value='"$x"')),), phrase="target.rods", rule="argument"),
    Case("sweep: unknown rig key in [sweep.set]", SWEEP,
         (sweep_cfg(_SWEEP_SET.format(param="n", values="[1]", key="sensor.nonsense",
                                      value='"$x"')),), phrase="nonsense", rule="argument"),
    Case("sweep: unknown rig key in [rig]", SWEEP,
         (sweep_cfg(_SWEEP_RIG.format(rig='"sensor.nonsense" = 1')),), phrase="nonsense",
         rule="argument"),
    Case("sweep: --trials 0", (*SWEEP, "--trials", "0"), (sweep_cfg(),), phrase="--trials",
         rule="argument"),
    Case("sweep: --trials -3", (*SWEEP, "--trials", "-3"), (sweep_cfg(),), phrase="--trials"),
    Case("sweep: --trials abc", (*SWEEP, "--trials", "abc"), (sweep_cfg(),), phrase="--trials"),
    Case("sweep: --spp 0", (*SWEEP, "--spp", "0"), (sweep_cfg(),), phrase="--spp", rule="argument"),
    Case("sweep: --spp -4", (*SWEEP, "--spp", "-4"), (sweep_cfg(),), phrase="--spp",
         rule="argument"),
    Case("sweep: --data bogus", (*SWEEP, "--data", "bogus"), (sweep_cfg(),),
         phrase="invalid choice"),
    Case("sweep: --workers -1", ("sweep", "{d}/cfg.toml", "--out", "{d}/sw", "--data", "analytic",
                                 "--workers", "-1", "--quiet"), (sweep_cfg(),),
         phrase="--workers", mode="subprocess", timeout=20, rule="argument"),
    Case("sweep: --scheduler notaurl", ("sweep", "{d}/cfg.toml", "--out", "{d}/sw", "--data",
                                        "analytic", "--scheduler", "notaurl", "--quiet"),
         (sweep_cfg(),), phrase="notaurl", mode="subprocess", timeout=20, rule="argument"),
    Case("sweep: --out is a file", ("sweep", "{d}/cfg.toml", "--out", "{d}/cfg.toml", "--data",
                                    "analytic", "--workers", "0", "--quiet"), (sweep_cfg(),),
         phrase=r"cfg\.toml"),
    Case("sweep: corrupt sweep.json in --out", SWEEP,
         (sweep_cfg(), text("sw/sweep.json", "{corrupt")), phrase=r"sweep\.json",
         rule="corrupt-file"),

    Case("sweep: config NaN value", SWEEP,
         (sweep_cfg(SWEEP_OK.replace("values = [0.1]", "values = [nan]")),), phrase="values|nan",
         rule="argument"),
    Case("sweep: config negative analytic_sigma_px", SWEEP,
         (sweep_cfg(SWEEP_OK.replace('analytic_sigma_px = "$x"', "analytic_sigma_px = -1")),),
         phrase="analytic_sigma_px"),
    Case("sweep: config fractional trials", SWEEP,
         (sweep_cfg(SWEEP_OK.replace("trials = 1", "trials = 1.5")),), phrase="trials"),
    Case("sweep: --workers abc", (*SWEEP, "--workers", "abc"), (sweep_cfg(),), phrase="--workers"),
    Case("sweep: resume with another config", SWEEP,
         (prior_sweep(), sweep_cfg(SWEEP_OK.replace("seed = 1", "seed = 2"))),
         phrase="different settings"),
    Case("sweep: resume with fewer --trials", (*SWEEP, "--trials", "1"), (prior_sweep(),),
         phrase="trials", rule="one-owner"),
    Case("sweep: resume adding trials", (*SWEEP, "--trials", "3"), (prior_sweep(),), exit=0,
         phrase="sweep t", check=sweep_complete(3), may_change=("sw/sweep.json",)),
    Case("sweep: resume over a truncated part", (*SWEEP, "--trials", "2"),
         (prior_sweep(mutate=_corrupt_first_part),), exit=0, phrase="sweep t",
         check=sweep_complete(2), may_change=("sw/sweep.json", "sw/results.parquet/*"),
         rule="corrupt-file"),
    Case("sweep: resume over a part of another sweep", (*SWEEP, "--trials", "2"),
         (prior_sweep(mutate=_swap_in_foreign_part),), exit=0,
         phrase=r"sweep t .* 1 chunks run", check=_foreign_set_aside,
         may_change=("sw/sweep.json", "sw/results.parquet/*"), rule="corrupt-file"),
    Case("sweep: --scheduler that cannot be reached",
         ("sweep", "{d}/cfg.toml", "--out", "{d}/sw", "--data", "analytic", "--scheduler",
          "tcp://127.0.0.1:9", "--quiet"), (sweep_cfg(),),
         phrase=r"--scheduler tcp://127\.0\.0\.1:9: cannot connect", mode="subprocess",
         timeout=60, rule="one-owner"),
    Case("sweep: SIGINT mid-run", ("sweep", "{d}/cfg.toml", "--out", "{d}/sw", "--data",
                                   "analytic", "--workers", "0", "--trials", "400", "--quiet"),
         (sweep_cfg(),), exit=130, phrase="interrupted", mode="subprocess", timeout=20,
         interrupt_when="sw/results.parquet/part-*.parquet", check=_parts_readable),

    # ---- report
    Case("report: corrupt result part", ("report", "{d}/sw", "--reports", "{d}/rep"),
         (prior_sweep(mutate=_corrupt_first_part),), phrase="part|parquet", rule="corrupt-file"),
    Case("report: --reports is a file", ("report", "{d}/sw", "--reports", "{d}/rep"),
         (prior_sweep(), text("rep", "a file\n")), phrase="rep"),
    Case("report: a part of another sweep", ("report", "{d}/sw", "--reports", "{d}/rep"),
         (prior_sweep(mutate=_swap_in_foreign_part),), phrase=r"part of another sweep",
         rule="corrupt-file"),
    Case("report: not a sweep folder", ("report", "{d}/x", "--reports", "{d}/rep"), (folder("x"),),
         phrase="not a sweep folder"),
    Case("report: no such folder", ("report", "{d}/x", "--reports", "{d}/rep"),
         phrase="not a sweep folder|no such"),
    Case("report: corrupt sweep.json", ("report", "{d}/sw", "--reports", "{d}/rep"),
         (text("sw/sweep.json", "{corrupt"),), phrase=r"sweep\.json", rule="corrupt-file"),
    Case("report: sweep.json without results", ("report", "{d}/sw", "--reports", "{d}/rep"),
         (text("sw/sweep.json", json.dumps({"identity": {"name": "t"}})),),
         phrase=r"no results|sweep\.json.*identity"),

    # ---- reproduce
    Case("reproduce: --seed -5", (*REPRO, "--seed", "-5"), phrase="--seed", rule="argument"),
    Case("reproduce: --trials 0", ("reproduce", "--reports", "{d}/rep", "--data", "analytic",
                                   "--trials", "0", "--quiet"), phrase="--trials"),
    Case("reproduce: --trials abc", ("reproduce", "--trials", "abc"), phrase="--trials"),
    Case("reproduce: --spp 0", (*REPRO, "--spp", "0"), phrase="--spp", rule="argument"),
    Case("reproduce: --seed abc", ("reproduce", "--seed", "abc"), phrase="--seed"),
    Case("reproduce: --data bogus", ("reproduce", "--data", "bogus"), phrase="invalid choice"),
    Case("reproduce: --rig with analytic data", (*REPRO, "--rig", "{d}/rig.toml"),
         (text("rig.toml", "[sensor]\nrows = 8\n"),), phrase="--rig", rule="other"),
    Case("reproduce: --compare-layout missing.toml",
         ("reproduce", "--reports", "{d}/rep", "--data", "rendered", "--trials", "1",
          "--compare-layout", "{d}/missing.toml", "--quiet"),
         phrase=r"--compare-layout {d}/missing\.toml: no such file", rule="message"),
    Case("reproduce: --compare-layout with analytic data",
         (*REPRO, "--compare-layout", "{d}/plan.toml"),
         (text("plan.toml", "[target]\nplacement = [[0.0, 0.0]]\n"),),
         phrase=r"--compare-layout .*applies to rendered data only", rule="other"),
    Case("reproduce: --reports is a file", ("reproduce", "--reports", "{d}/rep", "--data",
                                            "analytic", "--trials", "1", "--quiet"),
         (text("rep", "a file\n"),), phrase="rep"),

    # ---- issue 17: a verb replaces only what it wrote itself (calib.ledger)
    Case("calibrate: --out is the user's file",
         ("calibrate", "{d}/obs.csv", "--out", "{d}/notes.json"),
         (obs(), text("notes.json", "{\"mine\": true}\n")),
         phrase=r"--out .*notes\.json exists and linescan calibrate did not write it",
         rule="its-own"),
    Case("calibrate: --out is measure's output",
         ("calibrate", "{d}/obs.csv", "--out", "{d}/points.csv"),
         (obs(), written_by("points.csv", "X_w,Y_w\n0,0\n", "linescan measure")),
         phrase=r"points\.csv was written by linescan measure, not linescan calibrate",
         rule="its-own"),
    Case("calibrate: --out edited since calibrate wrote it",
         ("calibrate", "{d}/obs.csv", "--out", "{d}/model.json"),
         (obs(), written_by("model.json", "{}\n", "linescan calibrate", edited=True)),
         phrase=r"model\.json was changed since linescan calibrate wrote it", rule="its-own"),
    Case("calibrate: its own earlier --out is replaced",
         ("calibrate", "{d}/obs.csv", "--out", "{d}/model.json"),
         (obs(), written_by("model.json", "{}\n", "linescan calibrate")), exit=0,
         may_change=("model.json", ".linescan-written.json"), rule="its-own"),
    Case("measure: --out is the user's file", (*MEASURE[:4], "{d}/mine.csv"),
         (model(), pairs(), text("mine.csv", "x\n1\n")),
         phrase=r"mine\.csv exists and linescan measure did not write it", rule="its-own"),
    Case("detect: --out is the user's file", ("detect", "{d}/d", "--out", "{d}/mine.csv"),
         (detect_dir(), text("mine.csv", "x\n1\n")),
         phrase=r"mine\.csv exists and linescan detect did not write it", rule="its-own"),
    Case("detect: --report is the user's file",
         ("detect", "{d}/d", "--out", "{d}/obs.csv", "--report", "{d}/mine.csv"),
         (detect_dir(), text("mine.csv", "x\n1\n")),
         phrase=r"--report .*mine\.csv exists and linescan detect did not write it",
         rule="its-own"),
    Case("crossval: --out holds the user's crossval_points.csv",
         ("crossval", "{d}/obs.csv", "--grid", "3", "3", "--out", "{d}/cv"),
         (obs(), text("cv/crossval_points.csv", "x\n1\n")),
         phrase=r"crossval_points\.csv exists and linescan crossval did not write it",
         rule="its-own"),
    Case("plan: --out is the user's file", ("plan", "--out", "{d}/mine.toml"),
         (text("mine.toml", "# my notes\n"),),
         phrase=r"mine\.toml exists and linescan plan did not write it", rule="its-own"),
    Case("plan: --out's figure is the user's", ("plan", "--out", "{d}/p.toml"),
         (text("p.png", b"my picture"),),
         phrase=r"p\.png exists and linescan plan did not write it", rule="its-own"),
    Case("reproduce: --reports holds the user's table1.md", REPRO,
         (text("rep/table1.md", "# my table\n"),),
         phrase=r"table1\.md exists and linescan reproduce did not write it",
         rule="its-own"),
    Case("report: --reports holds the user's t.md", ("report", "{d}/sw", "--reports", "{d}/rep"),
         (prior_sweep(), text("rep/t.md", "# my notes on t\n")),
         phrase=r"t\.md exists and linescan report did not write it", rule="its-own"),
    Case("report: a budget's --reports holds the user's eb.csv",
         ("report", "{d}/eb.toml", "--reports", "{d}/rep"),
         (text("eb.toml", 'kind = "budget"\nname = "eb"\ntrials = 1\n'
                          'sources = ["rod_position_mm"]\n'),
          text("rep/eb.csv", "my,numbers\n")),
         phrase=r"eb\.csv exists and linescan report did not write it", rule="its-own"),
    Case("report: a paper fit's --reports holds the user's pf.png",
         ("report", "{d}/pf.toml", "--reports", "{d}/rep"),
         (text("pf.toml", 'kind = "paper_fit"\nname = "pf"\ntrials = 1\nverify_trials = 1\n'
                          '[reference]\nsigma_px = 0.4\nrod_position_mm = 0.3\n'
                          'map_placement_mm = 0.5\ntest_placement_mm = 0.4\n'),
          text("rep/pf.png", "my picture\n")),
         phrase=r"pf\.png exists and linescan report did not write it", rule="its-own"),
]


assert len({c.id for c in CASES}) == len(CASES), "duplicate row id"
