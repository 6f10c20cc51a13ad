"""Benchmark: the glossy lobe against the matte model, paired per repeat (issue 16).

The model of one placement of the 8-rod target (Table 1's rig, the default lasers) in both
cameras (:func:`calib.rod_bias.predict_image` × 2, the fast path), matte, metal and plastic
at GGX alpha 0.2 (``tests/bias_reference.illuminations``), the three back to back in each
repeat; prints the median process CPU times and the quartiles of the per-repeat ratios
glossy / matte (target <= 2). Runs against any checkout, so that a baseline can be timed
in alternation with this one:

    PYTHONPATH=TREE .venv/bin/python benchmarks/bench_lobe.py TREE [REPEATS]
"""

import sys
import time

import numpy as np


def main(argv):
    tree = argv[0] if argv else "."
    repeats = int(argv[1]) if len(argv) > 1 else 40
    sys.path.insert(0, tree)
    from calib.model import TABLE1
    from calib.rod_bias import predict_image
    from tests.bias_reference import illuminations, images

    ils = illuminations()
    X, Y = images()[0]
    fs = [lambda il=ils[n]: [predict_image(c, X, Y, il) for c in TABLE1]
          for n in ("matte", "metal0.2", "plastic0.2")]
    for f in fs:
        f()
    T = np.empty((repeats, 3))
    for i in range(repeats):
        for k, f in enumerate(fs):
            t0 = time.process_time()
            f()
            T[i, k] = time.process_time() - t0
    med = np.median(T, axis=0) * 1e3
    r1 = np.percentile(T[:, 1] / T[:, 0], [25, 50, 75])
    r2 = np.percentile(T[:, 2] / T[:, 0], [25, 50, 75])
    print(f"{tree}: CPU ms matte {med[0]:.2f}, metal {med[1]:.2f}, plastic {med[2]:.2f}; "
          f"metal/matte {r1[1]:.2f} ({r1[0]:.2f}-{r1[2]:.2f}), "
          f"plastic/matte {r2[1]:.2f} ({r2[0]:.2f}-{r2[2]:.2f}) (target <= 2)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
