"""The render folder: one render's files at a time, never a stranger's files overwritten.

SYNOPSIS::

    from sim.outdir import render_folder
    with render_folder("out/render", overwrite=False) as staging:
        render_dataset(rig, staging, ...)      # writes into a hidden staging folder
    # on success the staging files replace the folder's render files as one set

Rules (``linescan render --out DIR``):

- DIR missing or empty, or holding an earlier ``linescan render`` output (its
  ``manifest.json`` says so): rendered into. Anything else is refused unless
  ``overwrite``: a folder of other files is not the renderer's to change.
- The new render is written into a hidden staging folder inside DIR first and
  moved in only when complete, so a failed render leaves DIR as it was.
- Moving in, every file the earlier render wrote (:func:`calib.outputs.render_written`,
  from its manifest) that the new one does not write (e.g. ``cam1_t06.png`` after a
  re-render with fewer translations) is removed, so images of two renders (two
  seeds) are never mixed, and the caller is told which (``on_removed``). Other
  files (the user's notes and images, a detect output) are kept, even with
  ``overwrite``; a render file that would replace one of them is refused.
- DIR is locked (:func:`calib.dirlock.folder_lock`) for the whole render: two
  renders into one folder at once are refused.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path

from calib.dirlock import LOCK_NAME, folder_lock
from calib.errors import InputError, LinescanError, RenderError
from calib.outputs import RENDER_FILE_RE, RENDER_GENERATOR, render_written

__all__ = ["render_folder", "is_render_output", "make_output_dir", "RENDER_FILE_RE",
           "render_names"]

_STAGING_PREFIX = ".render-staging-"
GENERATOR = RENDER_GENERATOR


def render_names(n_translations: int) -> list[str]:
    """The files ``render_dataset`` writes for ``n_translations`` placements."""
    return ([f"cam{k}_t{t:02d}.png" for k in (1, 2) for t in range(int(n_translations))]
            + ["targets.csv", "truth.csv", "rig.json", "manifest.json"])


def _not_ours(out: Path, names) -> list[str]:
    """Of ``names``, those present in ``out`` that no earlier render wrote."""
    ours = {p.name for p in render_written(out)}
    return sorted(n for n in names if (out / n).exists() and n not in ours)


def _refuse_foreign(out: Path, clash: list[str]) -> None:
    if clash:
        shown = ", ".join(clash[:3]) + (", ..." if len(clash) > 3 else "")
        raise InputError(f"--out {out}: {len(clash)} file(s) the render would write are not "
                         f"an earlier render's ({shown}); --overwrite replaces only what a "
                         "render wrote, choose another folder or move them")


def is_render_output(directory) -> bool:
    """True when ``directory/manifest.json`` is a readable ``linescan render`` manifest."""
    try:
        doc = json.loads((Path(directory) / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and doc.get("generator") == GENERATOR


def _foreign_entries(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir()
                  if p.name != LOCK_NAME and not p.name.startswith(_STAGING_PREFIX))


def make_output_dir(path) -> Path:
    """Create the folder ``path`` (and its parents) if needed; RenderError naming it if not."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RenderError(f"cannot create output directory {str(out)!r}: "
                          f"{exc.strerror or exc}") from None
    return out


@contextlib.contextmanager
def render_folder(out_dir, overwrite: bool = False, names=None, on_removed=None):
    """Yield a staging folder to render into; on success its files become ``out_dir``'s.

    ``names``: the files the render will write (:func:`render_names`), if known, so
    that a clash with a file of the user's is refused before rendering.
    ``on_removed(names)`` is called with the earlier render's files that were removed.

    Raises
    ------
    InputError
        ``out_dir`` is a file, or a non-empty folder that is not an earlier render
        output and ``overwrite`` is false, or another render holds it.
    RenderError
        The folder cannot be created or written.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file, not a folder")
    if out.is_dir() and not overwrite:
        entries = _foreign_entries(out)
        if entries and not is_render_output(out):
            shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
            raise InputError(f"--out {out} is not empty ({shown}) and is not an earlier "
                             "'linescan render' output; choose an empty folder or give "
                             "--overwrite")
    if out.is_dir() and names is not None:
        _refuse_foreign(out, _not_ours(out, names))
    make_output_dir(out)
    with folder_lock(out, what="render"):
        staging = Path(tempfile.mkdtemp(prefix=_STAGING_PREFIX, dir=out))
        try:
            try:
                yield staging
            except (OSError, LinescanError) as exc:
                _rename_in_message(exc, staging, out)
                raise
            removed = _move_in(staging, out)
            if removed and on_removed is not None:
                on_removed(removed)
        finally:
            shutil.rmtree(staging, ignore_errors=True)


def _rename_in_message(exc, staging: Path, out: Path) -> None:
    """Errors name the user's folder, not the hidden staging one (in place)."""
    if isinstance(exc, OSError) and exc.filename is not None:
        exc.filename = str(exc.filename).replace(str(staging), str(out))
    exc.args = tuple(a.replace(str(staging), str(out)) if isinstance(a, str) else a
                     for a in exc.args)


def _move_in(staging: Path, out: Path) -> list[str]:
    """Move the staged render in; return the earlier render's files removed."""
    new = {p.name for p in staging.iterdir()}
    _refuse_foreign(out, _not_ours(out, new))
    stale = [p for p in render_written(out) if p.name not in new]
    try:
        # the old manifest goes first: a folder caught half-way never claims a complete render
        (out / "manifest.json").unlink(missing_ok=True)
        for p in stale:
            p.unlink(missing_ok=True)                    # not part of the new render
        for name in sorted(new - {"manifest.json"}) + ["manifest.json"] * ("manifest.json" in new):
            os.replace(staging / name, out / name)
    except OSError as exc:
        raise RenderError(f"cannot move the render into {str(out)!r}: "
                          f"{exc.strerror or exc}") from None
    return sorted(p.name for p in stale if p.name != "manifest.json")
