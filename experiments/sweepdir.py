"""A sweep's folder: result parts with checksums, ``sweep.json``, reading the results.

SYNOPSIS::

    from experiments import sweepdir
    doc = sweepdir.read_manifest("out/noise")      # {"identity": ..., "trials": n}
    df = sweepdir.load_results("out/noise")

Layout (``docs/experiments.md``): ``OUT/sweep.json`` (the settings that fix the
results, the trials per point), ``OUT/results.parquet/part-pPPPP-tAAAAA-BBBBB-<sha>.parquet``
(one finished chunk each, written by :func:`calib.fileio.write_atomic`; ``<sha>`` is
the first 16 hex digits of the sha256 of its bytes) and, while a sweep runs,
``OUT/.linescan.lock`` (:mod:`calib.dirlock`).

A part carries its sweep's identity inside it, not only in its name: the Parquet
key-value metadata ``linescan.sweep_part`` holds ``{"sweep": <identity hash>, "point",
"trials": [first, last]}`` (:func:`identity_hash` of ``sweep.json``'s identity), and its
rows' ``config``, ``point`` and ``trial`` columns must agree. A part that belongs to
another sweep, point or trials (copied in, say) is set aside as ``.foreign-<name>`` and
its trials run again; :func:`load_results` refuses it. Parts written before parts
carried a stamp are checked by their rows only.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import time
import warnings
from pathlib import Path

import pandas as pd

from calib.errors import InputError
from calib.fileio import write_atomic

#: Identity columns, in order, at the front of every results row.
KEY_COLUMNS = ("config", "sweep", "point", "x", "trial", "data", "method")


#: ``part-p<point>-t<first>-<last>-<sha256 of the bytes, 16 hex>.parquet``; parts written
#: before checksums (no last field) are still read, their Parquet footer checked instead.
_PART_RE = re.compile(r"^part-p(\d+)-t(\d+)-(\d+)(?:-([0-9a-f]{16}))?\.parquet$")


class CorruptPartWarning(UserWarning):
    """A result part failed its checksum; it is set aside and its trials run again."""


class ForeignPartWarning(UserWarning):
    """A result part belongs to another sweep; it is set aside and its trials run again."""


#: Parquet key-value metadata key of a part's stamp (module docstring).
STAMP_KEY = b"linescan.sweep_part"


def identity_hash(identity: dict) -> str:
    """sha256 (16 hex digits) of the canonical JSON of a sweep's identity."""
    text = json.dumps(identity, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def foreign(f: Path, point: int, trials, identity: dict | None) -> str | None:
    """Why the intact part ``f`` (named for ``point`` and ``trials``) is not a part of the
    sweep of ``identity`` (None: checked against its name only), or None when it is."""
    import pyarrow.parquet as pq
    stamp = (pq.read_schema(f).metadata or {}).get(STAMP_KEY)
    want = {"point": point, "trials": [min(trials), max(trials)]}
    if identity is not None:
        want["sweep"] = identity_hash(identity)
    if stamp is not None:
        got = json.loads(stamp)
        for k, v in want.items():
            if got.get(k) != v:
                return f"its stamp gives {k} {got.get(k)!r}, this sweep's is {v!r}"
    df = pd.read_parquet(f, columns=["config", "point", "trial"])
    if identity is not None and set(df["config"]) != {identity.get("name")}:
        return f"its rows are of config {sorted(set(df['config']))}, not {identity.get('name')!r}"
    if not (set(df["point"]) <= {point} and set(df["trial"]) <= set(trials)):
        return "its rows hold other points or trials than its name"
    return None


def _part_name(point: int, trials, digest: str) -> str:
    return f"part-p{point:04d}-t{min(trials):05d}-{max(trials):05d}-{digest}.parquet"


def _part_ok(f: Path, digest: str | None) -> bool:
    """The part's bytes match the checksum in its name (or, without one, its footer reads)."""
    try:
        if digest is not None:
            return hashlib.sha256(f.read_bytes()).hexdigest()[:16] == digest
        import pyarrow.parquet as pq
        pq.read_metadata(f)
        return True
    except Exception:        # unreadable in any way = corrupt
        return False


def _parts(parts_dir: Path):
    """``(path, point, trials, intact)`` of every part file, in name order."""
    out = []
    for f in sorted(parts_dir.glob("part-*.parquet")):
        m = _PART_RE.match(f.name)
        if m is None:
            out.append((f, -1, range(0), False))
            continue
        p, a, b, digest = m.groups()
        out.append((f, int(p), range(int(a), int(b) + 1), _part_ok(f, digest)))
    return out


def done_trials(parts_dir: Path, identity: dict | None = None) -> set:
    """(point, trial) pairs already written by intact parts of the sweep of ``identity``;
    corrupt parts and parts of another sweep are set aside."""
    done = set()
    for f, p, trials, ok in _parts(parts_dir):
        why = foreign(f, p, trials, identity) if ok else None
        if why is not None:
            aside = f.with_name(f".foreign-{f.name}")          # hidden: readers skip it
            os.replace(f, aside)
            warnings.warn(f"{f}: result part of another sweep ({why}); moved to {aside.name}, "
                          "its trials run again", ForeignPartWarning, stacklevel=2)
            continue
        if not ok:
            aside = f.with_name(f".corrupt-{f.name}")          # hidden: readers skip it
            os.replace(f, aside)
            warnings.warn(f"{f}: corrupt result part (checksum mismatch or unreadable); "
                          f"moved to {aside.name}, its trials run again", CorruptPartWarning,
                          stacklevel=2)
            continue
        done |= {(p, t) for t in trials}
    return done


def write_part(parts_dir: Path, df: pd.DataFrame, point: int, trials, *,
               identity: dict) -> Path:
    """Write one finished chunk, stamped with the sweep's ``identity``, point and trials."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    table = pa.Table.from_pandas(df, preserve_index=False)
    stamp = {"sweep": identity_hash(identity), "point": int(point),
             "trials": [int(min(trials)), int(max(trials))]}
    table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                           STAMP_KEY: json.dumps(stamp).encode()})
    buf = io.BytesIO()
    pq.write_table(table, buf)
    data = buf.getvalue()
    final = parts_dir / _part_name(point, trials, hashlib.sha256(data).hexdigest()[:16])
    write_atomic(final, data)               # hidden temporary name until complete
    return final


def read_manifest(out_dir) -> dict:
    """``OUT/sweep.json``: ``identity`` (what fixes the results) and ``trials`` per point.

    Raises
    ------
    InputError
        No such file (not a sweep folder), or a corrupt one.
    """
    path = Path(out_dir) / "sweep.json"
    if not path.is_file():
        raise InputError(f"{out_dir}: not a sweep folder (no sweep.json)")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: corrupt sweep manifest ({exc}); restore it or start the "
                         "sweep in a new folder") from None
    ident = doc.get("identity") if isinstance(doc, dict) else None
    if not isinstance(ident, dict) or not all(k in ident for k in _IDENTITY_KEYS) or not (
            isinstance(ident["sweeps"], list) and all(isinstance(s, dict) and "name" in s
                                                       and "param" in s for s in ident["sweeps"])):
        raise InputError(f"{path}: corrupt sweep manifest (no complete 'identity'); restore it "
                         "or start the sweep in a new folder")
    trials = doc.get("trials")
    if trials is not None and (not isinstance(trials, int) or trials < 1):
        raise InputError(f"{path}: corrupt sweep manifest ('trials' = {trials!r})")
    return doc


_IDENTITY_KEYS = ("name", "seed", "rig", "sweeps", "tiny", "data", "spp")


def check_manifest(out: Path, identity: dict, n_trials: int | None, default_trials: int) -> int:
    """Create or check ``sweep.json``; return the trials per point of this run.

    ``n_trials`` None: the folder's count (a new folder: ``default_trials``). A run with
    other settings, or fewer trials than the folder holds, is refused; more trials are
    recorded, and only the missing trials run.
    """
    path = out / "sweep.json"
    if path.exists():
        old = read_manifest(out)
        if old["identity"] != identity:
            diff = sorted(k for k in set(old["identity"]) | set(identity)
                          if old["identity"].get(k) != identity.get(k))
            raise InputError(f"{out} holds a sweep with different settings ({', '.join(diff)}); "
                             "use another --out or the same arguments")
        have = old.get("trials")                 # None: written before trials were recorded
        if n_trials is None:
            n_trials = default_trials if have is None else have
        if have is not None and n_trials < have:
            raise InputError(f"{out} holds {have} trials per point; --trials {n_trials} would "
                             f"leave a different sweep (a resume may only add trials: "
                             f"--trials >= {have})")
        if have == n_trials:
            return n_trials
        doc = {**old, "trials": n_trials}
    else:
        n_trials = default_trials if n_trials is None else n_trials
        doc = {"identity": identity, "trials": n_trials, "created": time.strftime("%FT%T")}
    write_atomic(path, json.dumps(doc, indent=2) + "\n")
    return n_trials


def load_results(out_dir) -> pd.DataFrame:
    """All finished rows of a sweep, in a canonical order (independent of how it ran).

    Each (point, trial, data, method) appears once: identical copies of a row (two
    parts covering one trial) are kept once, never averaged twice.

    Raises
    ------
    InputError
        No parts; a corrupt part (run the sweep again to recompute it); two parts that
        disagree about one trial.
    """
    parts = Path(out_dir) / "results.parquet"
    found = _parts(parts) if parts.is_dir() else []
    if not found:
        raise InputError(f"{out_dir}: no results (results.parquet/part-*.parquet)")
    bad = [f.name for f, _, _, ok in found if not ok]
    if bad:
        raise InputError(f"{parts}: corrupt result part(s) {', '.join(bad)}; run the same "
                         "'linescan sweep' again to recompute them")
    identity = read_manifest(out_dir)["identity"] if (Path(out_dir) / "sweep.json").is_file() \
        else None
    for f, p, trials, _ in found:
        why = foreign(f, p, trials, identity)
        if why is not None:
            raise InputError(f"{f}: result part of another sweep ({why}); run the same "
                             "'linescan sweep' again to set it aside and recompute its trials")
    frames = [pd.read_parquet(f).assign(_part=f.name) for f, _, _, _ in found]
    df = pd.concat(frames, ignore_index=True)
    arm = ["illumination"] if "illumination" in df.columns else []   # older parts: none
    key = ["point", "trial", "data", "method", *arm]
    df = df.drop_duplicates(subset=[c for c in df.columns if c != "_part"])
    clash = df[df.duplicated(key, keep=False)]
    if len(clash):
        r = clash.iloc[0]
        names = sorted(set(clash[(clash["point"] == r["point"]) & (clash["trial"] == r["trial"])]
                           ["_part"]))
        raise InputError(f"{parts}: parts {', '.join(names)} disagree about point {r['point']} "
                         f"trial {r['trial']}; remove the wrong one and run the sweep again")
    df = df.drop(columns="_part")
    return df.sort_values([*KEY_COLUMNS[2:], *arm]).reset_index(drop=True)
