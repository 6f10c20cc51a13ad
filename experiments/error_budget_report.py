"""The error budget's files: the config, ``<name>.{md,csv,png}``, and the ``budget`` verb's run.

SYNOPSIS::

    from experiments import error_budget_report as ebr
    ebr.report_from_config("experiments/error_budget.toml", "reports")   # linescan report
    ebr.budget_rig("my_rig.toml", "out/budget", trials=8)                # linescan budget

The config (``experiments/error_budget.toml``)::

    kind = "budget"          # marks a budget config for ``linescan report``
    name = "error_budget"    # reports/<name>.{md,csv,png}
    seed = 14
    trials = 20
    sigma_px = 0.055         # pixel noise, px (experiments.error_budget.DEFAULT_SIGMA_PX)
    corrected = true         # also the corrected arms
    workers = 2
    sources = [...]          # optional: only these tolerance keys (default: every one)
    [levels]                 # optional: overrides of calib.tolerances.TYPICAL (1σ each)
    [rendered]               # optional: the rendered rows (experiments.error_budget)
    trials = 3               # rendered trials per configuration
    spp = 64
    f_number = 8.0           # the speckle row's stop (0: no speckle row)

The computation and the figures' definitions: :mod:`experiments.error_budget`.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from calib.errors import InputError
from calib.fileio import save_figure, write_atomic
from calib.outputs import OutputSet

from . import error_budget as eb
from .tables import to_markdown

_CONFIG_KEYS = {"kind", "name", "description", "seed", "trials", "sigma_px", "corrected",
                "workers", "levels", "rig", "sources", "rendered"}
_RENDERED_KEYS = {"trials", "spp", "f_number"}


def is_budget_config(path) -> bool:
    """Whether ``path`` is a budget config file (a TOML with ``kind = "budget"``)."""
    p = Path(path)
    if not (p.is_file() and p.suffix == ".toml"):
        return False
    try:
        return tomllib.loads(p.read_text(encoding="utf-8")).get("kind") == "budget"
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, OSError):
        return False


def load_config(path) -> dict:
    """The budget config, checked (unknown key, types); InputError naming the key."""
    p = Path(path)
    try:
        cfg = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InputError(f"{p}: cannot read the budget config: {exc}") from None
    bad = sorted(set(cfg) - _CONFIG_KEYS)
    if bad:
        raise InputError(f"{p}: unknown key {bad[0]!r}")
    for k, typ in (("seed", int), ("trials", int), ("workers", int)):
        if k in cfg and (not isinstance(cfg[k], typ) or isinstance(cfg[k], bool) or cfg[k] < 0):
            raise InputError(f"{p}: {k} must be an integer >= 0, got {cfg[k]!r}")
    levels = {**eb.typical_levels(), **cfg.get("levels", {})}
    if "sources" in cfg:                     # run only these sources (with their companions)
        unknown = [k for k in cfg["sources"] if k not in eb.sources()]
        if unknown:
            raise InputError(f"{p}: sources: {unknown[0]!r} is not a tolerance key")
        keep = {*cfg["sources"], *(c for k in cfg["sources"] for c in eb.COMPANIONS.get(k, ()))}
        levels = {k: v for k, v in levels.items() if k in keep}
    rend = cfg.get("rendered")
    if rend is not None:
        if not isinstance(rend, dict) or set(rend) - _RENDERED_KEYS:
            bad = sorted(set(rend) - _RENDERED_KEYS) if isinstance(rend, dict) else ["rendered"]
            raise InputError(f"{p}: rendered: unknown key {bad[0]!r}")
        for k in ("trials", "spp"):
            v = rend.get(k, 1)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise InputError(f"{p}: rendered.{k} must be an integer >= 1, got {v!r}")
        f = rend.get("f_number", 0.0)
        if not isinstance(f, int | float) or isinstance(f, bool) or not (f == 0 or f >= 0.5):
            raise InputError(f"{p}: rendered.f_number must be 0 (no speckle) or >= 0.5, "
                             f"got {f!r}")
        rend = {"trials": rend.get("trials", 3), "spp": rend.get("spp", eb.RENDERED_SPP),
                "f_number": float(f)}
    return {"name": cfg.get("name", p.stem), "description": cfg.get("description", ""),
            "seed": cfg.get("seed", 14), "trials": cfg.get("trials", 20),
            "sigma_px": float(cfg.get("sigma_px", eb.DEFAULT_SIGMA_PX)),
            "corrected": bool(cfg.get("corrected", False)), "workers": cfg.get("workers", 1),
            "levels": levels, "rig": cfg.get("rig"), "rendered": rend}


def _arm(method, corrected) -> str:
    return f"{method} corrected" if corrected else method


def _fmt(v, sd=None, nd=3) -> str:
    if not np.isfinite(v):
        return "–"
    return f"{v:.{nd}f}" if sd is None or not np.isfinite(sd) else f"{v:.{nd}f} ± {sd:.{nd}f}"


def _xy_share(tab: pd.DataFrame, key: str) -> pd.Series:
    """Share of a source in Table 2's error (X and Y together), against ``key``
    (``""`` truth, ``"_map"`` map): (excess_x² + excess_y²) / (all − none)."""
    out = []
    for _, g in tab.groupby(["method", "corrected"], sort=False):
        ex = g[f"rms_x{key}_mm_excess"] ** 2 + g[f"rms_y{key}_mm_excess"] ** 2
        a = g[g["source"] == "all"]
        denom = float((a[f"rms_x{key}_mm_excess"] ** 2 + a[f"rms_y{key}_mm_excess"] ** 2).sum())
        out.append(ex / denom if denom > 0 else ex * np.nan)
    return pd.concat(out).reindex(tab.index)


def sensitivity(tab: pd.DataFrame) -> pd.DataFrame:
    """Per source, the uncorrected arms' excess per unit tolerance: residual (px, the two
    cameras' RMS), Table 2 against truth and map (mm, X and Y in quadrature)."""
    rows = {}
    for _, r in tab[~tab["corrected"].astype(bool)].iterrows():
        if r["source"] in ("none", "all") or not r["level"] > 0:
            continue
        d = rows.setdefault(r["source"], {"source": r["source"], "1σ": f"{r['level']:g}"})
        lv = r["level"]
        res = np.hypot(r["rms_px_cam1_excess"], r["rms_px_cam2_excess"]) / np.sqrt(2) / lv
        tru = np.hypot(r["rms_x_mm_excess"], r["rms_y_mm_excess"]) / lv
        mp = np.hypot(r["rms_x_map_mm_excess"], r["rms_y_map_mm_excess"]) / lv
        m = r["method"]
        d.update({f"{m} px/unit": f"{res:.3g}", f"{m} truth mm/unit": f"{tru:.3g}",
                  f"{m} map mm/unit": f"{mp:.3g}"})
    return pd.DataFrame(list(rows.values())).fillna("")


def _arm_tables(tab: pd.DataFrame, prefix: str = "") -> list[str]:
    """One Markdown table per arm of a budget table (``prefix`` before each heading)."""
    tab = tab.assign(share_truth=_xy_share(tab, ""), share_map=_xy_share(tab, "_map"))
    lines = []
    for (m, c), g in tab.groupby(["method", "corrected"], sort=False):
        rows = [{"source": r["source"],
                 "1σ": "" if not np.isfinite(r["level"]) else f"{r['level']:g}",
                 "T1 cam1 px": _fmt(r["rms_px_cam1"], r["rms_px_cam1_sd"]),
                 "T1 cam2 px": _fmt(r["rms_px_cam2"], r["rms_px_cam2_sd"]),
                 "T2 X truth": _fmt(r["rms_x_mm"], r["rms_x_mm_sd"]),
                 "T2 Y truth": _fmt(r["rms_y_mm"], r["rms_y_mm_sd"]),
                 "T2 X map": _fmt(r["rms_x_map_mm"], r["rms_x_map_mm_sd"]),
                 "T2 Y map": _fmt(r["rms_y_map_mm"], r["rms_y_map_mm_sd"]),
                 "share truth": _fmt(r["share_truth"], nd=2),
                 "share map": _fmt(r["share_map"], nd=2)} for _, r in g.iterrows()]
        lines += [f"\n## {prefix}{_arm(m, c)}\n", to_markdown(pd.DataFrame(rows))]
    return lines


def markdown(tab: pd.DataFrame, name: str, how: str, rendered: pd.DataFrame | None = None,
             rendered_how: str = "") -> str:
    """The budget as Markdown: one table per arm, then the ranking; then, given, the
    rendered rows (``rendered``: their budget table; ``rendered_how``: how they were made)."""
    lines = [f"# Error budget: {name}\n", how + "\n",
             "Figures: mean ± sd over trials. Table 1: reprojection RMS per camera (px). "
             "Table 2: RMS over the 21 test points against the truth (where the rod really "
             "stands) and against the map point it was placed on (the paper's figure), mm. "
             "Share: the source's part of Table 2's error (X and Y in quadrature) from "
             "everything at once, its excess over `none` squared over `all`'s "
             "(experiments/error_budget.py).\n"]
    lines += _arm_tables(tab)
    tab = tab.assign(share_truth=_xy_share(tab, ""), share_map=_xy_share(tab, "_map"))
    lines += ["\n## Sensitivity (uncorrected arms)\n",
              "Each figure's excess over `none` (in quadrature) per unit of the tolerance's 1σ "
              "(the tolerance's own unit): how much a figure grows per unit, at the typical "
              "level. Table 2: X and Y in quadrature.\n",
              to_markdown(sensitivity(tab))]
    lines.append("\n## Which tolerance to tighten first (wang2022, uncorrected)\n")
    w = tab[(tab["method"] == "wang2022") & (~tab["corrected"].astype(bool))
            & (~tab["source"].isin(["none", "all"]))]
    w = w.sort_values("share_truth", ascending=False)
    for _, r in w.head(6).iterrows():
        lines.append(f"- `{r['source']}` (1σ {r['level']:g}): {100 * r['share_truth']:.0f} % of "
                     f"Table 2's error against the truth, {100 * r['share_map']:.0f} % against "
                     f"the map; residual +{r['rms_px_cam1_excess']:.3f} / "
                     f"+{r['rms_px_cam2_excess']:.3f} px (in quadrature)")
    if rendered is not None:
        lines += ["\n# Rendered rows: the sources that act through light\n",
                  rendered_how + " `none` here is the rendered rig without these sources "
                  "(the detector's own error included): compare a rendered row with the "
                  "rendered `none`, not with the analytic rows above; `all` is these sources "
                  "together. The corrected arms are the ones to read: uncorrected, the "
                  "detection bias dominates every row.\n"]
        lines += _arm_tables(rendered, "rendered: ")
    return "\n".join(lines) + "\n"


def figure(tab: pd.DataFrame, title: str, rendered: pd.DataFrame | None = None) -> Figure:
    """Bars per source: excess residual (px) and Table 2 excess against truth and map (mm);
    a second row of panels for the rendered rows, when given."""
    tabs = [tab] if rendered is None else [tab, rendered]
    arms = list(dict.fromkeys(zip(tab["method"], tab["corrected"])))
    heights = [t["source"].nunique() * len(arms) for t in tabs]
    fig = Figure(figsize=(11, 1.2 + 0.32 * sum(heights)))
    grid = fig.subplots(len(tabs), 3, squeeze=False, sharey="row",
                        gridspec_kw={"height_ratios": heights})
    for row, (t, label) in enumerate(zip(tabs, ("", "rendered: "))):
        _bars(grid[row], t, label)
    grid[0][2].legend(fontsize=7, loc="lower right")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def _bars(axes, tab: pd.DataFrame, label: str) -> None:
    """One row of :func:`figure`'s panels: the bars of one budget table."""
    arms = list(dict.fromkeys(zip(tab["method"], tab["corrected"])))
    src = [s for s in dict.fromkeys(tab["source"]) if s != "none"]
    y = np.arange(len(src))
    h = 0.8 / len(arms)
    colours = ["tab:blue", "tab:orange", "tab:green", "tab:cyan", "tab:red", "tab:purple"]
    for i, (m, c) in enumerate(arms):
        g = tab[(tab["method"] == m) & (tab["corrected"] == c)].set_index("source").reindex(src)
        res = np.hypot(g["rms_px_cam1_excess"], g["rms_px_cam2_excess"]) / np.sqrt(2)
        tru = np.hypot(g["rms_x_mm_excess"], g["rms_y_mm_excess"])
        mp = np.hypot(g["rms_x_map_mm_excess"], g["rms_y_map_mm_excess"])
        for ax, v in zip(axes, (res, tru, mp)):
            ax.barh(y + i * h, v, height=h, color=colours[i % len(colours)], label=_arm(m, c))
    for ax, t in zip(axes, ("Table 1 residual: excess (px)", "Table 2 vs truth: excess XY (mm)",
                            "Table 2 vs map: excess XY (mm)")):
        ax.set_title(label + t, fontsize=9)
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(y + 0.4 - h / 2, src, fontsize=8)
    axes[0].invert_yaxis()


def owns_report(path) -> bool:
    """True for a file of an earlier budget report (``linescan report``'s own record, as
    for a sweep's report): its ``.md`` opens with the header :func:`markdown` writes."""
    md = Path(path).with_suffix(".md")
    try:
        with open(md, encoding="utf-8") as fh:
            return fh.readline().startswith("# Error budget: ")
    except (OSError, UnicodeDecodeError):
        return False


def report_paths(out_dir, name: str) -> list[Path]:
    """The files of one budget report: ``<name>.md``, ``.csv``, ``.png``."""
    return [Path(out_dir) / f"{name}.{e}" for e in ("md", "csv", "png")]


def check_report_outputs(paths) -> None:
    """Refuse, before any work, to replace a file that is not an earlier budget report
    (:func:`owns_report`) nor this verb's own (:func:`calib.ledger.check_owned`)."""
    from calib import ledger

    for p in paths:
        if not owns_report(p):
            ledger.check_owned("--reports", p)


def write_report(tab: pd.DataFrame, rows: pd.DataFrame, out_dir, name: str, how: str,
                 inputs=(), owns=None, rendered: pd.DataFrame | None = None,
                 rendered_how: str = "") -> list[Path]:
    """Write ``<name>.md``, ``<name>.csv`` (the summary) and ``<name>.png`` as one set.

    ``owns``: the writer's own record of an earlier report (:class:`calib.outputs.OutputSet`;
    None: the ledger's). ``rendered``: the rendered rows' budget table (then the CSV has a
    first column ``data``, ``analytic`` or ``rendered``)."""
    out = Path(out_dir)
    paths = report_paths(out, name)
    out.mkdir(parents=True, exist_ok=True)
    csv = tab if rendered is None else pd.concat(
        [tab.assign(data="analytic"), rendered.assign(data="rendered")], ignore_index=True)
    if rendered is not None:
        csv = csv[["data", *tab.columns]]
    with OutputSet(*paths, inputs=inputs, owns=owns):
        write_atomic(paths[0], markdown(tab, name, how, rendered, rendered_how))
        write_atomic(paths[1], csv.to_csv(index=False, float_format="%.6g"))
        save_figure(figure(tab, f"{name}: each tolerance alone, then all together", rendered),
                    paths[2])
    return paths


def rendered_rows(rig, levels: dict, rendered: dict, seed: int, workers: int, progress: bool,
                  command: str):
    """The rendered rows (:func:`experiments.error_budget.run`, ``data="rendered"``, both
    arms): ``(table, how)``. ``rendered``: ``trials``, ``spp``, ``f_number``."""
    rows = eb.run(rig, levels, rendered["trials"], seed, corrected=True, workers=workers,
                  progress=progress, data="rendered", spp=rendered["spp"],
                  f_number=rendered["f_number"])
    f = rendered["f_number"]
    how = (f"Rendered Monte Carlo, {rendered['trials']} trials per configuration (seed {seed}: "
           f"the analytic rows' first trials), {rendered['spp']} spp, the render seed per "
           "trial, the detector's own error (no added pixel noise), every method without and "
           "with the detection-bias correction (told the lasers, rod diameter and PSF as "
           "measured)" + (f", speckle at f/{f:g}" if f > 0 else ", no speckle row")
           + f". Made by `{command}`.")
    return eb.summarise(rows, levels), how


def report_from_config(config_path, reports_dir, progress: bool = True) -> list[Path]:
    """``linescan report experiments/error_budget.toml``: run the budget, write its files."""
    from calib.rig import load_rig

    cfg = load_config(config_path)
    check_report_outputs(report_paths(reports_dir, cfg["name"]))
    rig = load_rig(cfg["rig"])
    rows = eb.run(rig, cfg["levels"], cfg["trials"], cfg["seed"], cfg["sigma_px"],
                  corrected=cfg["corrected"], workers=cfg["workers"], progress=progress)
    how = (f"Analytic Monte Carlo, {cfg['trials']} trials per configuration (seed "
           f"{cfg['seed']}, the same trials for every configuration), pixel noise σ = "
           f"{cfg['sigma_px']:g} px, the rig {cfg['rig'] or 'scenes/default.toml'} with its "
           f"planned placement. Made by `linescan report {config_path}`. "
           + (cfg["description"] or ""))
    rend, rhow = (None, "") if cfg["rendered"] is None else rendered_rows(
        rig, cfg["levels"], cfg["rendered"], cfg["seed"], cfg["workers"], progress,
        f"linescan report {config_path}")
    return write_report(eb.summarise(rows, cfg["levels"]), rows, reports_dir, cfg["name"], how,
                        inputs=[("config", config_path)], owns=owns_report, rendered=rend,
                        rendered_how=rhow)


def budget_rig(rig_path, out_dir, trials: int = 8, seed: int = 14,
               sigma_px: float = eb.DEFAULT_SIGMA_PX, workers: int = 2,
               corrected: bool = False, progress: bool = False, rendered: dict | None = None):
    """``linescan budget RIG``: the rig's own tolerances, each alone and all together.

    ``rendered`` (``trials``, ``spp``; ``linescan budget --rendered``): also the rendered
    rows of the rig's sources that act through light, speckle at the rig's own f-number
    when its ``[optics] speckle`` is on. Returns ``(table, paths, rendered table or
    None)``; the files are ``budget.{md,csv,png}`` in ``out_dir``. Raises InputError when
    the rig has no tolerance, or, rendered, none that acts through light.
    """
    from calib.rig import load_rig

    rig = load_rig(rig_path)
    levels = eb.rig_levels(rig)
    if not levels:
        raise InputError(f"rig {rig_path or 'scenes/default.toml'}: no [tolerances] set "
                         "(all zero): nothing to budget; give the 1σ of your rig's tolerances")
    rend, rhow = None, ""
    if rendered is not None:       # refused before the analytic work when nothing is lit
        f = rig.optics.f_number if rig.optics.speckle else 0.0
        eb.lit_configurations(rig, levels, f)
    rows = eb.run(rig, levels, trials, seed, sigma_px, corrected=corrected, workers=workers,
                  progress=progress)
    tab = eb.summarise(rows, levels)
    how = (f"Analytic Monte Carlo, {trials} trials per configuration (seed {seed}), pixel "
           f"noise σ = {sigma_px:g} px, the rig {rig_path}. Made by `linescan budget`.")
    if rendered is not None:
        rend, rhow = rendered_rows(rig, levels, {**rendered, "f_number": f}, seed, workers,
                                   progress, "linescan budget --rendered")
    paths = write_report(tab, rows, out_dir, "budget", how,
                         inputs=[] if rig_path is None else [("RIG", rig_path)],
                         rendered=rend, rendered_how=rhow)
    return tab, paths, rend


def summary_lines(tab: pd.DataFrame, rendered: pd.DataFrame | None = None) -> list[str]:
    """What ``linescan budget`` prints: per arm, all tolerances together (then, given, the
    rendered rows' ``all``, prefixed ``rendered``)."""
    out = []
    both = [("", tab)] + ([] if rendered is None else [("rendered ", rendered)])
    for label, r in ((lb, r) for lb, t in both for _, r in t[t["source"] == "all"].iterrows()):
        out.append(f"{label}{_arm(r['method'], bool(r['corrected']))}: residual "
                   f"{r['rms_px_cam1']:.3f} / {r['rms_px_cam2']:.3f} px; Table 2 RMS against "
                   f"the truth X {r['rms_x_mm']:.3f} Y {r['rms_y_mm']:.3f} mm, against the map "
                   f"X {r['rms_x_map_mm']:.3f} Y {r['rms_y_map_mm']:.3f} mm (± "
                   f"{r['rms_x_mm_sd']:.3f} / {r['rms_y_mm_sd']:.3f} sd over trials)")
    return out
