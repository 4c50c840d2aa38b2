"""Cost of FMI 3 co-simulation Event Mode (decision D17) on the FMI 3 Van der Pol test FMU
(tests/fmu_sources/fmi3_shell.c), 2000 communication steps of 10 ms:

* ``Event Mode``            the FMU declares hasEventMode / mightReturnEarlyFromDoStep; the block
                            uses Event Mode and finishes early-returned steps itself (fmus.cs_events)
* ``rollback snapshots``    the same FMU with ``event_mode=False``: it may return early, so the
                            master saves an engine snapshot (getFMUState) every step
* ``fast path``             the FMU without hasEventMode: the compiled one-call-per-step helper

Run:  python benchmarks/bench_fmi3_events.py [--repeats 5]   (medians; say the load, ``uptime``)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import _bench  # noqa: F401 - pins BLAS threads before numpy

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "fmu_sources"))


def main(argv=None):
    import build3

    from cosim import simulate
    from fmus import FmuBlock
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        ev = build3.build3("VanDerPol", d)
        plain = build3.build3("VanDerPol", d, event_mode=False)
        rows = []
        for label, path, em in (("Event Mode", ev, True), ("rollback snapshots", ev, False),
                                ("fast path", plain, True)):
            t, res = _bench.median_time(lambda: simulate(FmuBlock(path, event_mode=em), 20.0, step=0.01),
                                        a.repeats)
            rows.append((label, t, float(res.batched("vanderpol3.x0")[-1, 0])))
        for label, t, x in rows:
            print(f"{label:20s} {t * 1e3:8.1f} ms   {t / 2000 * 1e6:6.1f} us/step   x0(20) = {x:.12f}")


if __name__ == "__main__":
    main()
