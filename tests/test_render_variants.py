"""Renders on every variant the code supports: thread counts, scalar_rgb, the no-LLVM
fallback, and cuda_ad_rgb where a GPU exists (skipped, with the reason, where none does).

Each variant runs ``linescan render`` then the detection of ``linescan detect`` in a fresh
process (a process has one Mitsuba variant at a time), and the detected rod centres are
held to the truth of ``truth.csv`` (scalar) or to the CPU render (GPU).
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from calib.detect_dir import detect_directory
from calib.rig import load_rig
from sim.cache import RenderCache

pytestmark = pytest.mark.render
ROOT = Path(__file__).resolve().parents[1]
#: Largest |detected - u_true| of a 10 mm rod: the lit-arc bias reaches ~1.1 px
#: (docs/rendering.md, Findings), plus Monte Carlo noise at 16 spp.
MAX_BIAS_PX = 1.5


def _render(out, *args, env_extra=None, drop_llvm_path=False):
    env = dict(os.environ)
    if drop_llvm_path:
        env.pop("DRJIT_LIBLLVM_PATH", None)
    env.update(env_extra or {})
    r = subprocess.run([sys.executable, "-c", "import sys; from experiments.cli_main import main; "
                        "sys.exit(main(sys.argv[1:]))", "render", "--no-cache", "--quiet",
                        "--translations", "1", "--out", str(out), *args],
                       capture_output=True, text=True, env=env, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr
    return json.loads((out / "manifest.json").read_text()), r.stderr


def _detected_vs_truth(out):
    obs, _ = detect_directory(out)
    truth = pd.read_csv(out / "truth.csv")
    m = obs.merge(truth, on=["camera", "translation", "rod"])
    return m, (m["u"] - m["u_true"]).to_numpy()


def test_render_is_bitwise_the_same_for_any_thread_count(render_variant):
    """Why the render-cache key leaves the Dr.Jit thread count out."""
    import drjit as dr

    from sim.mitsuba_env import mitsuba
    from sim.render import render_cameras

    if not render_variant.startswith("llvm_"):
        pytest.skip(f"{render_variant}: Dr.Jit's thread pool drives only the LLVM variants")
    mitsuba(render_variant)
    rig = load_rig()
    pos = rig.target.positions().query("translation == 3")
    before = dr.thread_count()
    try:
        lines = []
        for n in (1, 2, 3):
            dr.set_thread_count(n)
            lines.append(render_cameras(rig, pos, (1, 2), spp=64, seed=11,
                                        cache=RenderCache(enabled=False)))
    finally:
        dr.set_thread_count(before)
    for other in lines[1:]:
        for cid in (1, 2):
            assert np.array_equal(lines[0][cid], other[cid])


@pytest.mark.slow
@pytest.mark.parametrize("how", ["--variant scalar_rgb", "no libLLVM"])
def test_scalar_variant_renders_and_its_rods_are_detected(tmp_path, how):
    """``--variant scalar_rgb`` and the fallback when no libLLVM loads both render a data
    set whose rods ``linescan detect`` finds where truth.csv puts them."""
    if how == "no libLLVM":
        man, err = _render(tmp_path, "--spp", "16",
                           env_extra={"DRJIT_LIBLLVM_PATH": "/nonexistent/libLLVM.so"})
        assert "falling back to the slow scalar_rgb variant" in err
    else:
        man, _ = _render(tmp_path, "--spp", "16", "--variant", "scalar_rgb")
    assert man["variant"] == "scalar_rgb"
    m, du = _detected_vs_truth(tmp_path)
    rig = load_rig()
    for cid in (1, 2):
        assert (m["camera"] == cid).sum() >= rig.target.rods - 2      # a few may be flagged
    assert np.all(np.abs(du) < MAX_BIAS_PX), du


def _cuda_missing() -> str | None:
    code = ("import drjit as dr, mitsuba as mi; "
            "print('cuda_ad_rgb' in mi.variants(), dr.has_backend(dr.JitBackend.CUDA))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    if r.returncode != 0:
        return f"cannot query Dr.Jit's backends: {r.stderr.strip().splitlines()[-1:]}"
    compiled, backend = r.stdout.split()
    if compiled != "True":
        return "this Mitsuba build has no cuda_ad_rgb variant"
    if backend != "True":
        return "no CUDA GPU (Dr.Jit has no CUDA backend here): cuda_ad_rgb is not exercised"
    return None


def test_cuda_variant_matches_the_cpu(tmp_path):
    """cuda_ad_rgb renders the same scene (sensor, mesh, lasers) as the CPU: at 4096 spp the
    detected centres agree to Monte Carlo noise (~0.015 px rms a rod at 4096 spp, so the
    difference of two renders ~0.02 px rms)."""
    why = _cuda_missing()
    if why:
        pytest.skip(why)
    gpu, cpu = tmp_path / "gpu", tmp_path / "cpu"
    man_g, _ = _render(gpu, "--spp", "4096", "--variant", "cuda_ad_rgb")
    _render(cpu, "--spp", "4096")
    assert man_g["variant"] == "cuda_ad_rgb"
    a, _ = _detected_vs_truth(gpu)
    b, _ = _detected_vs_truth(cpu)
    m = a.merge(b, on=["camera", "translation", "rod"], suffixes=("_gpu", "_cpu"))
    assert len(m) >= 12
    d = (m["u_gpu"] - m["u_cpu"]).to_numpy()
    assert np.sqrt(np.mean(d ** 2)) < 0.05 and np.abs(d).max() < 0.1, d
