"""Checking and reading calibration observations (the observations table).

SYNOPSIS::

    from calib.observations import read_observations_csv, validate_observations
    df = read_observations_csv("obs.csv")
    per_cam = validate_observations(df)       # {1: (X_w, Y_w, u), 2: (X_w, Y_w, u)}

The table's columns and units are defined in ``docs/conventions.md``
("Observations table"). Every defect raises :class:`~calib.errors.InputError`
or :class:`~calib.errors.DegenerateDataError` with a one-line message naming
the column, the row and the problem.
"""

from __future__ import annotations

import csv
import difflib
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:   # pandas is imported inside the functions: loading a model never needs it
    import pandas as pd

from .defaults import DEFAULT_WIDTH_PX
from .errors import DegenerateDataError, InputError
from .init_linear import check_not_collinear
from .model import N_PARAMS

REQUIRED_COLUMNS = ("camera", "X_w", "Y_w", "u")
OPTIONAL_COLUMNS = ("translation", "rod")
#: Largest |X_w|, |Y_w| accepted, mm (1 km): beyond it a coordinate is a typo or an overflow
#: (1e308 would overflow the fit's squares and pass for collinear points).
MAX_ABS_MM = 1e6


def _where(i: int, source: str | None) -> str:
    # 0-based table row; in a CSV with a header the data row i is on line i + 2
    return f"row {i}" if source is None else f"{source} line {i + 2}"


def _check_columns(df: pd.DataFrame) -> None:
    cols = [str(c) for c in df.columns]
    missing = [c for c in REQUIRED_COLUMNS if c not in cols]
    if not missing:
        return
    hints = []
    for c in missing:
        close = [x for x in cols if x.strip().lower() == c.lower()]
        close = close or difflib.get_close_matches(c, cols, n=1, cutoff=0.6)
        if close:
            hints.append(f"{close[0]!r} for {c!r}?")
    hint = f" (did you mean {', '.join(hints)})" if hints else ""
    raise InputError(f"observations lack column(s) {', '.join(missing)}{hint}; "
                     f"required: {', '.join(REQUIRED_COLUMNS)}; found: {', '.join(cols)}")


def numeric_column(df: pd.DataFrame, col: str, source: str | None) -> np.ndarray:
    """Column ``col`` as finite float64, shape (n,); else InputError naming the first bad row
    (``source``: the CSV's name, rows are then given as 1-based file lines)."""
    import pandas as pd
    s = df[col]
    if s.dtype == bool:
        raise InputError(f"column {col!r} must be numeric, got booleans")
    if isinstance(s.dtype, np.dtype) and s.dtype.kind in "fiu":
        a = s.to_numpy(dtype=float)        # numeric already: what to_numeric would return
    else:
        conv = pd.to_numeric(s, errors="coerce")
        bad = conv.isna() & s.notna()
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            v = s.iloc[i]
            v = v.item() if isinstance(v, np.generic) else v
            raise InputError(f"column {col!r} is not numeric at {_where(i, source)}: {v!r}")
        a = conv.to_numpy(dtype=float)
    nonfinite = ~np.isfinite(a)
    if nonfinite.any():
        i = int(np.flatnonzero(nonfinite)[0])
        raise InputError(f"column {col!r} has a non-finite value ({a[i]}) at "
                         f"{_where(i, source)} ({int(nonfinite.sum())} such rows)")
    return a


def validate_observations(df, *, width_px: int | None = DEFAULT_WIDTH_PX,
                          source: str | None = None) -> dict[int, tuple]:
    """Check an observations table and split it per camera.

    Parameters
    ----------
    df : pandas.DataFrame
        Columns ``camera`` (1 or 2), ``X_w``, ``Y_w`` (mm), ``u`` (px, distorted,
        as observed); extra columns are ignored.
    width_px : int or None
        Sensor width; every ``u`` must lie on the sensor ``[-0.5, width_px - 0.5]``
        (``docs/conventions.md``). ``None`` skips the check.
    source : str, optional
        File name, used to report CSV line numbers instead of row indices.

    Returns
    -------
    dict
        ``{camera_id: (X_w, Y_w, u)}`` for ids 1 and 2, each a float64 array of
        shape (N_k,).

    Raises
    ------
    InputError
        Missing or misnamed columns; non-numeric, NaN or inf values; a camera id
        other than 1 or 2; one camera missing; ``u`` off the sensor.
    DegenerateDataError
        Fewer points than the 8 parameters of a camera; collinear points (a
        single translation of the target, n = 1); constant ``u``; duplicated points.
    """
    import pandas as pd
    if not isinstance(df, pd.DataFrame):
        raise InputError(f"observations must be a pandas DataFrame, got {type(df).__name__}")
    if len(df) == 0:
        raise InputError("observations table is empty" if source is None else
                         f"{source}: observations table is empty (a header line, no data rows)")
    _check_columns(df)
    cam = numeric_column(df, "camera", source)
    X = numeric_column(df, "X_w", source)
    Y = numeric_column(df, "Y_w", source)
    u = numeric_column(df, "u", source)
    for name, a in (("X_w", X), ("Y_w", Y)):
        far = np.abs(a) > MAX_ABS_MM
        if far.any():
            i = int(np.flatnonzero(far)[0])
            raise InputError(f"column {name!r}: coordinate out of range ({a[i]:g} mm, limit "
                             f"±{MAX_ABS_MM:g} mm) at {_where(i, source)}")
    for name in OPTIONAL_COLUMNS:
        if name in df.columns:
            a = numeric_column(df, name, source)
            frac = (a != np.round(a)) | (a < 0)
            if frac.any():
                i = int(np.flatnonzero(frac)[0])
                raise InputError(f"column {name!r} must hold integers >= 0, got {a[i]:g} at "
                                 f"{_where(i, source)}")
    bad_id = ~np.isin(cam, (1.0, 2.0))
    if bad_id.any():
        i = int(np.flatnonzero(bad_id)[0])
        v = df["camera"].iloc[i]
        v = v.item() if isinstance(v, np.generic) else v
        raise InputError(f"camera id must be 1 or 2, got {v!r} at "
                         f"{_where(i, source)}")
    _check_on_sensor(u, width_px, source)
    out = {}
    for cid in (1, 2):
        sel = np.flatnonzero(cam == cid)
        if sel.size == 0:
            present = sorted({int(c) for c in cam})
            raise InputError(f"no observations for camera {cid} (cameras present: {present}); "
                             "both cameras 1 and 2 are needed")
        Xk, Yk, uk = X[sel], Y[sel], u[sel]
        if sel.size < N_PARAMS:
            raise DegenerateDataError(f"camera {cid} has {sel.size} points, fewer than its "
                                      f"{N_PARAMS} parameters")
        _check_duplicates(cid, Xk, Yk, sel, source)
        try:
            check_not_collinear(Xk, Yk)
        except DegenerateDataError as exc:
            raise DegenerateDataError(f"camera {cid}: {exc}") from None
        if np.ptp(uk) == 0.0:
            raise DegenerateDataError(f"camera {cid}: all u are equal ({uk[0]}): "
                                      "the camera sees no variation")
        out[cid] = (Xk, Yk, uk)
    return out


def replace_u(df, per_camera: dict, u_px, *, width_px: int | None = DEFAULT_WIDTH_PX) -> dict:
    """:func:`validate_observations` of ``df`` with its ``u`` replaced by ``u_px``, from the
    arrays ``per_camera`` that it gave for ``df``: only the new ``u`` is checked (finite, on
    the sensor, not constant per camera); ``camera``, ``X_w``, ``Y_w`` are those already
    checked. The bias-correction loop refits the same table with ``u - b``, px.

    Parameters
    ----------
    df : pandas.DataFrame
        The table ``per_camera`` was validated from.
    per_camera : dict
        ``validate_observations(df)``.
    u_px : array-like, shape (len(df),)
        The new pixel coordinates, px.

    Returns
    -------
    dict
        ``{camera_id: (X_w, Y_w, u)}``, equal to ``validate_observations(df.assign(u=u_px))``.
    """
    u = np.asarray(u_px, dtype=float)
    if u.shape != (len(df),) or not np.all(np.isfinite(u)):
        raise InputError("corrected u must be finite, one per observation")
    _check_on_sensor(u, width_px, None)
    cam = df["camera"].to_numpy(float)
    out = {}
    for cid in (1, 2):
        uk = u[np.flatnonzero(cam == cid)]
        if np.ptp(uk) == 0.0:
            raise DegenerateDataError(f"camera {cid}: all u are equal ({uk[0]}): "
                                      "the camera sees no variation")
        out[cid] = (per_camera[cid][0], per_camera[cid][1], uk)
    return out


def _check_on_sensor(u, width_px, source):
    """InputError naming the first ``u`` (px) off the sensor [-0.5, width_px - 0.5]; no
    check when ``width_px`` is None."""
    if width_px is None:
        return
    off = (u < -0.5) | (u > width_px - 0.5)
    if off.any():
        i = int(np.flatnonzero(off)[0])
        raise InputError(f"u = {u[i]} at {_where(i, source)} is off the sensor "
                         f"[-0.5, {width_px - 0.5}] px ({int(off.sum())} such rows)")


def _check_duplicates(cid, X, Y, rows, source):
    order = np.lexsort((Y, X))
    same = (np.diff(X[order]) == 0.0) & (np.diff(Y[order]) == 0.0)
    if same.any():
        j = int(np.flatnonzero(same)[0])
        a, b = sorted((int(rows[order[j]]), int(rows[order[j + 1]])))
        raise DegenerateDataError(
            f"camera {cid}: duplicated point (X_w, Y_w) = ({X[order[j]]}, {Y[order[j]]}) at "
            f"{_where(a, source)} and {_where(b, source)} ({int(same.sum())} duplicates)")


def read_observations_csv(path) -> pd.DataFrame:
    """Read an observations CSV (header line, comma-separated) into a DataFrame.

    Values are not checked here; pass the result to :func:`validate_observations`
    (with ``source=path``) or to :func:`calib.calibrate`.

    Raises
    ------
    InputError
        If the file is empty, not valid CSV, or not text.
    OSError
        If it cannot be opened.
    """
    import pandas as pd
    try:
        df = pd.read_csv(path, skipinitialspace=True)
    except pd.errors.EmptyDataError:
        raise InputError(f"{path}: file is empty (no header line)") from None
    except pd.errors.ParserError as exc:
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else "parse error"
        raise InputError(f"{path}: malformed CSV: {msg}") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text CSV file (cannot decode as UTF-8)") from None
    header = _header(path)
    dup = sorted({c for c in header if header.count(c) > 1})
    if dup:
        raise InputError(f"{path}: column(s) {', '.join(map(repr, dup))} appear more than once "
                         "in the header line")
    df.columns = [str(c).strip() for c in df.columns]
    return df


def _header(path) -> list[str]:
    """The header line's column names, as written (pandas would rename a duplicate)."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            return [c.strip() for c in next(csv.reader(fh, skipinitialspace=True), [])]
    except (TypeError, ValueError, csv.Error):    # a buffer or an odd file: pandas read it
        return []


#: How far an observation's map position may be from its rod's in the targets, mm
#: (ours: far below any printing or placement error, far above float rounding).
TARGETS_TOL_MM = 1e-6


def check_targets(obs: pd.DataFrame, targets: pd.DataFrame, source: str = "targets") -> None:
    """Refuse targets that disagree with the observations they are to complete.

    Every observation with ``translation`` and ``rod`` must find that rod in ``targets``
    at its own ``(X_w, Y_w)`` (within :data:`TARGETS_TOL_MM`): a ``targets.csv`` from
    another render would otherwise give the bias correction the wrong neighbours.

    Raises
    ------
    InputError
        Observations without ``translation``/``rod`` (the targets cannot be matched), a
        rod missing from the targets, or one at another position; the first is named.
    """
    if not {"translation", "rod"} <= set(obs.columns):
        raise InputError(f"{source}: the observations have no 'translation' and 'rod' "
                         "columns, so their rods cannot be matched to the targets")
    key = ["translation", "rod"]
    m = obs[key + ["X_w", "Y_w"]].merge(targets[key + ["X_w", "Y_w"]], on=key, how="left",
                                         suffixes=("", "_target"), indicator=True)
    missing = np.flatnonzero((m["_merge"] == "left_only").to_numpy())
    if missing.size:
        r = m.iloc[missing[0]]
        raise InputError(f"{source}: translation {int(r['translation'])}, rod {int(r['rod'])} "
                         f"of the observations is not in the targets ({missing.size} "
                         "observation(s) unmatched)")
    d = np.hypot(m["X_w"] - m["X_w_target"], m["Y_w"] - m["Y_w_target"]).to_numpy(float)
    bad = np.flatnonzero(~(d <= TARGETS_TOL_MM))
    if bad.size:
        r = m.iloc[bad[0]]
        raise InputError(f"{source}: translation {int(r['translation'])}, rod {int(r['rod'])} "
                         f"stands at ({r['X_w_target']:g}, {r['Y_w_target']:g}) mm in the "
                         f"targets but at ({r['X_w']:g}, {r['Y_w']:g}) mm in the observations "
                         f"({bad.size} observation(s) disagree): targets from another "
                         "layout?")


def standing_alone_note(obs: pd.DataFrame) -> str | None:
    """The line that says how the bias correction treats observations without
    ``translation`` or ``rod`` (None when both are there)."""
    if "translation" not in obs.columns:
        return ("no 'translation' column: every observation is corrected as a rod "
                "standing alone (no neighbour shadows or hides it)")
    if "rod" not in obs.columns:
        return ("no 'rod' column: the rods of a translation are told apart by their "
                "(X_w, Y_w)")
    return None
