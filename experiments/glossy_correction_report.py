"""The report of :mod:`experiments.glossy_correction`: per finish, each arm's mean ± SE over the
trials (the floors: over trials × draws) and the per-finish statistics, as
``reports/glossy_correction*.md``."""

from __future__ import annotations

import math

import pandas as pd

__all__ = ["ARMS", "paired_ratio", "write_report"]

#: Report order and wording of the arms.
ARMS = {"sweep": "the sweep's corrected arm (loop at the estimated cameras)",
        "sweep_test_exact": "the sweep's arm, test pairs exact",
        "true_bias": "(a) true bias: u - (noise-free detection - truth), one fit",
        "true_bias_test_exact": "(a), test pairs exact",
        "true_bias_kept": "(a) on the floors' rods (the model's at the true cameras)",
        "exact_cal": "exact calibration on the floors' rods, test pairs u - b_nf",
        "model_true_cams": "(b) model at the true cameras, every row the model predicts",
        "model_true_cams_test_exact": "(b), test pairs exact",
        "model_true_cams_drop": "(b) without the rows the correction leaves out",
        "model_true_cams_drop_test_exact": "(b) without them, test pairs exact",
        "iid_full": "(d) floor: i.i.d. σ, every rod (the summary's floor)",
        "iid_kept": "(d) floor: i.i.d. σ, this trial's kept rods",
        "het_kept": "(d) floor: each rod's own σ, kept rods",
        "het_kept_test_exact": "(d) that floor's calibration, test pairs exact",
        "het_exact_cal": "(d) exact calibration, that floor's test pairs",
        "iid_corrected": "(e) noise-free detections + i.i.d. σ, the sweep's corrected arm",
        "iid_corrected_rows": "(e)'s floor: the truth + the same draws, on the rows it kept",
        "ref_noise": "(f) as (e), corrected by a second seed's noise-free render, one fit",
        "ref_noise_rows": "(f)'s floor: the truth + the same draws"}


def paired_ratio(g, arm, floor, label):
    # one line: the ratio of the two arms' means and their paired difference (the same
    # draws), X and Y; nothing when either arm is missing (older CSVs)
    a, b = (g[g["arm"] == k].reset_index(drop=True) for k in (arm, floor))
    if not len(a) or len(a) != len(b):
        return []
    parts = []
    for ax, col in (("X", "rms_x_mm"), ("Y", "rms_y_mm")):
        d = a[col] - b[col]
        parts.append(f"{ax} {a[col].mean() / b[col].mean():.2f} × (paired difference "
                     f"{d.mean():.3f} ± {d.std() / math.sqrt(len(d)):.3f} mm)")
    return [f"{label}: " + ", ".join(parts) + "."]


def write_report(rows: pd.DataFrame, stats: pd.DataFrame, path, argv) -> None:
    """``reports/glossy_correction.md``: per finish, each arm's mean ± SE over trials (X, Y)
    and the per-finish statistics."""
    from calib.fileio import write_atomic

    spp = ", ".join(str(int(v)) for v in
                    (stats["spp"].unique() if "spp" in stats else [256]))   # 256: older CSVs
    lines = ["# Why the correction missed the floor on glossy rods: one input swapped at a time",
             "", f"Made by `python -m experiments.glossy_correction {' '.join(argv)}` "
             "(module docstring: the arms). wang2022, Table 2's RMS against the truth, mean ± "
             "SE over the trials (the floors: over trials × draws); the sweep's rig, exposure, "
             f"{spp} spp and seeds (trial k is the sweep's trial k).", ""]
    for name, g in rows.groupby("finish", sort=False):
        st = stats[stats["finish"] == name].iloc[0]
        lines += [f"## {name}", "",
                  f"{int(st.trials)} trials, {int(st.n_obs)} calibration observations; random σ "
                  f"{st.sigma_px:.4f} px (test rods {st.sigma_test_px:.4f}); noise-dependent "
                  f"bias (each rod's mean over trials minus its noise-free detection) "
                  f"{st.noise_bias_rms_px:.3f} px RMS against {st.noise_bias_se_px:.3f} px "
                  f"for none (test rods {st.noise_bias_test_rms_px:.3f} / "
                  f"{st.noise_bias_test_se_px:.3f}); model − noise-free "
                  f"{st.model_minus_nf_rms_px:.3f} px RMS (test rods "
                  f"{st.model_minus_nf_test_rms_px:.3f})"
                  + (f", the reference's own Monte Carlo part {st.nf_mc_rms_px:.3f} px RMS "
                     "(two render seeds)" if "nf_mc_rms_px" in st else "")
                  + "; rows the model leaves out at the "
                  f"true cameras {int(st.n_model_amb)}, the sweep's loop at the estimated "
                  f"ones {int(st.n_left_out_sweep)}.", "",
                  "| arm | X (mm) | Y (mm) | n |", "|---|---|---|---|"]
        for arm, text in ARMS.items():
            a = g[g["arm"] == arm]
            se = a[["rms_x_mm", "rms_y_mm"]].std() / math.sqrt(len(a))
            lines.append(f"| {text} | {a['rms_x_mm'].mean():.3f} ± {se['rms_x_mm']:.3f} | "
                         f"{a['rms_y_mm'].mean():.3f} ± {se['rms_y_mm']:.3f} | {len(a)} |")
        lines += ["", *paired_ratio(g, "iid_corrected", "iid_corrected_rows",
                                     "(e) over its floor"),
                  *paired_ratio(g, "ref_noise", "ref_noise_rows", "(f) over its floor"), ""]
    write_atomic(path, "\n".join(lines))
