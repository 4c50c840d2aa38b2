"""ChevBot 1D against the measured velocities of Table IV: the printed model, and a calibrated variant.

Table IV (section 4.4.3, :data:`plants.presets.TABLE_IV`) drives untethered ChevBots in burst mode:
pulses per burst, burst delay, an average power range, the measured velocity and the thesis's 1D
simulation (docs/reproduction.md regenerates the table with this model's values).

The table gives neither the repetition rate nor the pulse width. Assumptions (stated wherever a number
is reported): 5 kHz (the Fig. 4-5 setting), the rig's 20 ns pulses, the midpoint of the power range,
the robot centred in the 800×600 µm spot (the tracking loop keeps it there), peak irradiance at the
spot centre on the actuator, μ_s = 0.4 as the table's caption says.

Each burst is one heating/cooling cycle of the actuator (τ = 1.8 ms, eq. 4-19), so the robot's
displacement per burst settles within ~25 ms after the last pulse; the velocity is that displacement
over the burst period ``N / rate + delay``. Simulating the burst and the settling (not the idle rest
of the delay) makes one evaluation of all four tests one batched run of ~35 ms.

Calibration (reported as a fit, decision D6): the free parameters are the **actuator gain factor
G** (multiplying the FEA gain K of eq. 4-19, i.e. the steady-state displacement per irradiance;
the lumped physical model of Table II gives ~78× the FEA value, so G ~ 10²  is within the seed's own
spread) and the **friction coefficient μ_s** (μ_d = 0.825 μ_s, the Table III ratio). They are
estimated by least squares on log-velocities with scipy, the simulator evaluated batched (the
finite-difference Jacobian's perturbations are instances of the same run).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cosim import simulate
from plants.presets import FIRST_ORDER, TABLE_III
from plants.presets import TABLE_IV as _TABLE_IV

from .chevbot import chevbot_1d

#: (pulses per burst, burst delay [s], average power range [W], measured [m/s], thesis 1D [m/s]) per
#: test, a view of :data:`plants.presets.TABLE_IV`
TABLE_IV = tuple((t["pulses"].value, t["burst_delay"].value, (t["power_min"].value, t["power_max"].value),
                  t["measured"].value, t["simulated_1d"].value) for t in _TABLE_IV.values())
MU_S = TABLE_III["mu_s"].value   # the Table IV caption's mu_s = 0.4 (Table III)
RATE = 5e3          # Hz, assumed (not in Table IV)
WIDTH = 20e-9       # s, the rig's pulse width
SETTLE = 25e-3      # s simulated after the last pulse of the burst
MU_D_RATIO = round(TABLE_III["mu_d"].value / TABLE_III["mu_s"].value, 12)  # 0.825 (0.33 / 0.4)
K_FEA = FIRST_ORDER["untethered"].K

#: A FIT, not a seed value: ``calibrate(fit_tests=(1, 4), free=("G", "rate"))`` with mu_s = 0.4 (the
#: Table IV caption) — tests 1 and 4 (slowest and fastest) fitted, 2 and 3 held out. Result:
#: G = 43.08, rate = 1238 Hz; errors: test 1 -0.0 %, test 4 +0.0 % (fitted), test 2 -41.7 %,
#: test 3 -19.0 % (held out). Regenerate with ``python examples/calibrate_chevbot.py`` (~90 s);
#: docs/reproduction.md discusses it; tests/test_systems_chevbot.py pins it.
CALIBRATED = {"G": 43.08, "rate": 1238.0, "mu_s": MU_S, "fit_tests": (1, 4)}

#: A FIT, not used by any system: ``calibrate(fit_tests=(1, 2, 4), free=("G", "rate", "mu_s"))`` —
#: three parameters on three tests, test 3 held out; the fit's output rounded to 4 digits (mu_s ends
#: near its lower bound 0.05). Kept to show that even three free parameters cannot bring the tests
#: within 10 % (docs/reproduction.md generates its errors from these values, table
#: chevbot_calibration_3). Regenerate with
#: ``python examples/calibrate_chevbot.py --fit 1 2 4 --free G rate mu_s`` (~5 min).
CALIBRATED_3 = {"G": 54.64, "rate": 1132.0, "mu_s": 0.0506, "fit_tests": (1, 2, 4)}


def burst_velocities(G, mu_s, tests=(1, 2, 3, 4), rate=RATE, power="mid", step=1e-5, dt_internal=5e-9,
                     contact="clamp", extra=None):
    """Velocities [m/s] (negative = backward) of the printed 1D model for each (G, mu_s, rate) set and
    each Table IV test, from ONE batched run. ``G``, ``mu_s`` (and ``rate``) are scalars or arrays of
    equal length m; returns (m, len(tests)). ``G = 1`` is the model as printed."""
    G, mu_s, rate = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, float)) for a in (G, mu_s, rate)))
    rows = [(g, m, f, TABLE_IV[i - 1]) for g, m, f in zip(G, mu_s, rate) for i in tests]
    pw = {"mid": lambda r: 0.5 * (r[0] + r[1]), "low": lambda r: r[0], "high": lambda r: r[1]}[power]
    n = len(rows)
    values = {
        "laser.pulses_per_burst": np.array([r[3][0] for r in rows]),
        "laser.burst_delay": np.array([r[3][1] for r in rows]),
        "laser.rate": np.array([r[2] for r in rows]),
        "power.value": np.array([pw(r[3][2]) for r in rows]),
        "actuator.K": np.array([r[0] * K_FEA for r in rows]),
        "body.mu_s": np.array([[r[1], r[1]] for r in rows]),
        "body.mu_d": np.array([[MU_D_RATIO * r[1]] * 2 for r in rows]),
        "body.dt_internal": dt_internal,
    }
    values.update(extra or {})
    t_end = max(r[3][0] / r[2] for r in rows) + SETTLE
    d = chevbot_1d(rate=RATE, duty=0.0, width=WIDTH, mode=2, P_avg=0.4, contact=contact)
    res = simulate(d, t_end, step=step, n=n, values=values, record=["body.x"], interval=t_end, progress=False)
    x = res.batched("body.x")
    disp = x[-1] - x[0]
    period = np.array([r[3][0] / r[2] + r[3][1] for r in rows])
    return (disp / period).reshape(len(G), len(tests))


@dataclass
class Calibration:
    params: dict                         # fitted values
    fixed: dict                          # values held fixed
    fit_tests: tuple
    velocities: np.ndarray               # model, all four tests [m/s] (magnitudes)
    measured: np.ndarray
    stderr: dict = field(default_factory=dict)
    rel_error: np.ndarray = field(init=False)

    def __post_init__(self):
        self.rel_error = self.velocities / self.measured - 1.0

    def preset(self) -> dict:
        return {**self.fixed, **self.params, "fit_tests": self.fit_tests}

    def table(self) -> str:
        rows = ["test  measured [um/s]  calibrated [um/s]  error   role"]
        for i in range(4):
            role = "fitted" if (i + 1) in self.fit_tests else "held out"
            rows.append(f"{i + 1:4d}  {self.measured[i] * 1e6:15.1f}  {self.velocities[i] * 1e6:17.1f}  "
                        f"{self.rel_error[i] * 100:+5.1f} %  {role}")
        return "\n".join(rows)


#: how each free parameter enters the optimizer: (to internal, from internal, lower, upper)
_PARAM_MAPS = {
    "G": (np.log, np.exp, 0.0, np.log(1e4)),
    "rate": (np.log, np.exp, np.log(500.0), np.log(60e3)),      # the rig's 0.5-60 kHz
    "mu_s": (lambda v: v, lambda v: v, 0.05, 1.5),
}


def calibrate(fit_tests=(1, 4), free=("G", "rate"), x0=None, fixed=None, verbose=0) -> Calibration:
    """Least-squares fit of the ``free`` parameters (of G, rate, mu_s) to the measured speeds of
    ``fit_tests`` (log residuals); the finite-difference Jacobian's perturbations run as instances
    of one batched simulation. Returns fitted values, the model on all four tests and, when the fit
    has degrees of freedom left, standard errors from the Gauss-Newton matrix."""
    from scipy.optimize import least_squares
    start = {"G": 100.0, "rate": RATE, "mu_s": MU_S}
    start.update(x0 or {})
    fixed = {k: v for k, v in {"G": 1.0, "rate": RATE, "mu_s": MU_S, **(fixed or {})}.items() if k not in free}
    meas = np.array([TABLE_IV[i - 1][3] for i in fit_tests])
    # finite-difference step in the internal coordinates: stick-slip makes the response piecewise
    # smooth on small scales, so the step must be well above that (3 % in G or rate)
    rel = 0.03
    maps = [_PARAM_MAPS[k] for k in free]

    def unpack(p):
        vals = dict(fixed)
        vals.update({k: float(m[1](x)) for k, m, x in zip(free, maps, p)})
        return vals

    cache = {}

    def evaluate(p):
        key = tuple(np.round(p, 12))
        if key not in cache:
            sets = [unpack(p)] + [unpack(p + rel * np.eye(len(p))[j]) for j in range(len(p))]
            v = -burst_velocities([s["G"] for s in sets], [s["mu_s"] for s in sets], tests=fit_tests,
                                  rate=[s["rate"] for s in sets])
            cache[key] = np.log(np.maximum(v, 1e-12))
        return cache[key]

    def fun(p):
        return evaluate(p)[0] - np.log(meas)

    def jac(p):
        lv = evaluate(p)
        return ((lv[1:] - lv[0]) / rel).T

    p0 = np.array([m[0](start[k]) for k, m in zip(free, maps)])
    sol = least_squares(fun, p0, jac=jac, bounds=([m[2] for m in maps], [m[3] for m in maps]),
                        verbose=verbose, max_nfev=40)
    vals = unpack(sol.x)
    stderr = {}
    dof = len(fit_tests) - len(free)
    if dof > 0:
        s2 = float(sol.fun @ sol.fun) / dof
        cov = s2 * np.linalg.pinv(sol.jac.T @ sol.jac)
        for j, (k, m) in enumerate(zip(free, maps)):
            sd = float(np.sqrt(cov[j, j]))
            stderr[k] = vals[k] * sd if m[0] is np.log else sd
    v_all = -burst_velocities([vals["G"]], [vals["mu_s"]], rate=[vals["rate"]])[0]
    return Calibration({k: vals[k] for k in free}, fixed, tuple(fit_tests), v_all,
                       np.array([r[3] for r in TABLE_IV]), stderr)
