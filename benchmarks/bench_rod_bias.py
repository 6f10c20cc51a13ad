"""Benchmark: the rod-centre model (calib.rod_bias) and the bias-corrected calibration.

Times, on the default rig (Table 1, scenes/default.toml lasers, 10 mm rods):

* the model for one placement of the 8-rod target in both cameras
  (:func:`calib.rod_bias.predict_image` × 2, the fast path) — target <= 5 ms;
  with a glossy finish (steel and plastic, GGX 0.2: the microfacet lobe of
  :mod:`calib.microfacet`) beside the matte one, side by side — target <= 2 × matte;
  the same through the whole detector (``path="detect"``) for comparison;
* ``calibrate_corrected`` (the Heikkilä loop, wang2022 and ma2014) against the
  uncorrected ``calibrate`` on the same 2 × 56 (ma2014: 2 × 15) biased observations,
  run side by side — target: corrected <= 3 × uncorrected; with the parts of one
  corrected calibration (its image plan, one bias prediction of every observation)
  so that the ratio can be read: the loop runs ``iterations + 1`` fits and as many
  predictions;
* the lone-rod table that ``measure --correct-bias`` reads above 256 pairs
  (:class:`calib.layout_bias.LoneTable`, 101 × 101 nodes: its largest).

Prints medians and ratios.

    .venv/bin/python benchmarks/bench_rod_bias.py [--repeats 50]
"""

from __future__ import annotations

import argparse
import time

from timing import median_time


def both(fn, repeats):
    """Median wall time and median process CPU time (on a shared, loaded machine the
    CPU time is the steadier figure of the code's own cost), s."""
    return median_time(fn, repeats), median_time(fn, repeats, time.process_time)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=50)
    a = ap.parse_args(argv)
    from calib import synthetic
    from calib.bias_correction import bias_camera, observation_bias
    from calib.image_plan import image_plan
    from calib.lasers import read_illumination
    from calib.model import TABLE1
    from calib.rod_bias import predict_image
    from calib.stereo import calibrate
    from experiments import protocol
    from scenes import __file__ as scenes_init

    ill = read_illumination(scenes_init.replace("__init__.py", "default.toml"))
    g = synthetic.target_points().query("translation == 0")
    X, Y = g["X_w"].to_numpy(), g["Y_w"].to_numpy()
    t_fast, c_fast = both(lambda: [predict_image(c, X, Y, ill) for c in TABLE1], a.repeats)
    t_det, c_det = both(lambda: [predict_image(c, X, Y, ill, path="detect") for c in TABLE1],
                        max(5, a.repeats // 5))
    print(f"model, 2 cameras x 8 rods, fast path:   wall {t_fast * 1e3:7.2f} ms, CPU "
          f"{c_fast * 1e3:7.2f} ms  (target <= 5 ms)")
    print(f"model, 2 cameras x 8 rods, detect path: wall {t_det * 1e3:7.2f} ms, CPU "
          f"{c_det * 1e3:7.2f} ms  (CPU ratio {c_det / c_fast:.1f})")
    # the microfacet lobe (issue 16): the same call with a glossy finish, side by side
    from calib.lasers import illumination_from_rig
    from calib.rig import load_rig
    for kind, over in (("metal", {"rod_eta": [2.9] * 3, "rod_k": [3.0] * 3}), ("plastic", {})):
        gl = illumination_from_rig(load_rig(overrides={"target": {
            "rod_surface": kind, "rod_roughness": 0.2, **over}}))
        t_m, c_m = both(lambda: [predict_image(c, X, Y, ill) for c in TABLE1], a.repeats)
        t_g, c_g = both(lambda gl=gl: [predict_image(c, X, Y, gl) for c in TABLE1], a.repeats)
        print(f"model, 2 x 8 rods, {kind:7s} GGX 0.2:     wall {t_g * 1e3:7.2f} ms, CPU "
              f"{c_g * 1e3:7.2f} ms  vs matte {c_m * 1e3:.2f} ms side by side: CPU ratio "
              f"{c_g / c_m:.2f} (target <= 2)")
    # the lone-rod table of measure --correct-bias over many pairs: 101 x 101 nodes (a
    # 1 m x 1 m field at 10 mm, its largest), each rod alone, both cameras
    from calib.layout_bias import LoneTable
    _, c_lone = both(lambda: LoneTable(tuple(TABLE1), ill, (-500.0, 500.0), (-700.0, 300.0),
                                       step_mm=(10.0, 10.0)), max(3, a.repeats // 15))
    print(f"lone-rod table, 101 x 101 nodes, 2 cameras: CPU {c_lone:7.3f} s")
    true = {1: TABLE1[0], 2: TABLE1[1]}

    def corrected(obs, m):
        return calibrate(obs, m, correct_bias=True, rig=ill)

    for method in ("wang2022", "ma2014"):
        obs = synthetic.observe(TABLE1, protocol.calibration_points(method))
        obs = obs.assign(u=obs["u"] + observation_bias(true, obs, ill))
        reps = max(3, a.repeats // 10)
        t_plain, c_plain = both(lambda obs=obs, m=method: calibrate(obs, m), reps)
        t_corr, c_corr = both(lambda obs=obs, m=method: corrected(obs, m), reps)
        model = corrected(obs, method)
        it = model.fit_info["bias_correction"]["iterations"]
        plan = image_plan(obs)
        cams = {k: bias_camera(model, k) for k in (1, 2)}
        _, c_plan = both(lambda obs=obs: image_plan(obs), reps)
        _, c_bias = both(lambda obs=obs, p=plan, c=cams: observation_bias(c, obs, ill, plan=p),
                         reps)
        print(f"{method}: calibrate wall {t_plain * 1e3:7.2f} / CPU {c_plain * 1e3:7.2f} ms, "
              f"corrected wall {t_corr * 1e3:7.2f} / CPU {c_corr * 1e3:7.2f} ms ({it} "
              f"iterations): ratio wall {t_corr / t_plain:.1f}, CPU {c_corr / c_plain:.1f} "
              "(target <= 3)")
        print(f"{'':10s}parts (CPU): {it + 1} fits ~ {(it + 1) * c_plain * 1e3:.1f} ms, "
              f"{it + 1} bias predictions x {c_bias * 1e3:.1f} ms, image plan "
              f"{c_plan * 1e3:.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
