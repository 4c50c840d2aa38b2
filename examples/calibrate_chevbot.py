"""Calibrate the ChevBot 1D model against the measured velocities of Table IV and print the fit.

    python examples/calibrate_chevbot.py                       # free G and rate, fit tests 1 and 4
    python examples/calibrate_chevbot.py --fit 1 2 4 --free G rate mu_s
"""
import argparse
import time

from plants.systems.calibration import burst_velocities, calibrate

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fit", type=int, nargs="+", default=[1, 4], help="Table IV tests to fit")
    ap.add_argument("--free", nargs="+", default=["G", "rate"], choices=["G", "rate", "mu_s"])
    args = ap.parse_args()
    t0 = time.time()
    printed = -burst_velocities([1.0], [0.4])[0]
    print("printed model (G = 1, mu_s = 0.4, 5 kHz) [um/s]:", ", ".join(f"{v * 1e6:.3f}" for v in printed))
    cal = calibrate(fit_tests=tuple(args.fit), free=tuple(args.free))
    print(f"fit on tests {tuple(args.fit)}: " + ", ".join(f"{k} = {v:.4g}" for k, v in cal.params.items())
          + f"; fixed {cal.fixed}; stderr {cal.stderr or 'not estimable (no degrees of freedom left)'}")
    print(cal.table())
    print(f"wall time {time.time() - t0:.1f} s")
