"""The rendered comparison's tables of experiments.placement_auto (reports/
placement_auto_rendered.md): the three methods at their defaults, ordered per level and
axis, with each swap the rendered trials make and its paired z. Synthetic per-trial rows
with known RMS: exact."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from experiments import placement_auto as pa


def _rows(rms_by_arm: dict, trials: int = 4, jitter: float = 0.0) -> pd.DataFrame:
    out = []
    for (method, s), (x, y) in rms_by_arm.items():
        for t in range(trials):
            e = jitter * (-1) ** t
            out.append({"status": "ok", "method": method, "placement_mm": s, "trial": t,
                        "rms_x_mm": x + e, "rms_y_mm": y, "rms_x_map_mm": x + e,
                        "rms_y_map_mm": y, "pred_sigma_x_mm": 0.1, "pred_sigma_y_mm": 0.1})
    return pd.DataFrame(out)


ANALYTIC = _rows({("wang2022", 0.3): (0.5, 0.3), ("ma2014", 0.3): (0.4, 0.2),
                  ("wang2022p auto", 0.3): (0.3, 0.25), ("wang2022p S=0.5", 0.3): (0.1, 0.1)})
RENDERED = _rows({("wang2022", 0.3): (0.6, 0.3), ("ma2014", 0.3): (0.5, 0.2),
                  ("wang2022p auto", 0.3): (0.55, 0.25),
                  ("wang2022 corrected", 0.3): (0.5, 0.3), ("ma2014 corrected", 0.3): (0.4, 0.2),
                  ("wang2022p auto corrected", 0.3): (0.3, 0.25)}, jitter=0.01)


def test_ordering_uses_the_default_arms_and_names_each_swap_with_its_z():
    lines = pa.ordering_lines(ANALYTIC, RENDERED)
    x = next(ln for ln in lines if ln.startswith("| 0.3 | X |"))
    cells = [c.strip() for c in x.strip("|").split("|")]
    # "wang2022p S=0.5" is not a default arm: left out although it is lowest
    assert cells[2] == "wang2022p < ma2014 < wang2022"
    assert cells[3:7] == ["ma2014 < wang2022p < wang2022", "no",
                          "wang2022p < ma2014 < wang2022", "yes"]
    # the swap: MS(wang2022p) − MS(ma2014) per trial, (0.55 ± 0.01)² − (0.5 ± 0.01)²
    d = [(0.55 + e) ** 2 - (0.5 + e) ** 2 for e in (0.01, -0.01, 0.01, -0.01)]
    mean = sum(d) / 4
    se = math.sqrt(sum((v - mean) ** 2 for v in d) / 3 / 4)
    assert cells[7] == f"ma2014 < wang2022p: {mean:+.3g} ± {se:.2g} (z {mean / se:.1f})"
    y = next(ln for ln in lines if ln.startswith("| 0.3 | Y |"))
    assert y.endswith("| yes | ma2014 < wang2022p < wang2022 | yes | – |")


def test_summary_table_gives_each_arm_per_data():
    lines = pa.summary_lines(ANALYTIC, RENDERED)
    row = next(ln for ln in lines if ln.startswith("| 0.3 | wang2022p |"))
    vals = [float(c) for c in row.strip("|").split("|")[2:]]
    assert vals[0] == pytest.approx(0.3, abs=5e-5) and vals[1] == pytest.approx(0.25, abs=5e-5)
    assert vals[2] == pytest.approx(math.sqrt((0.56 ** 2 + 0.54 ** 2) / 2), abs=5e-5)
    assert vals[4] == pytest.approx(math.sqrt((0.31 ** 2 + 0.29 ** 2) / 2), abs=5e-5)
    assert len(lines) == 2 + 3 + 1
