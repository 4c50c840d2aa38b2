"""The dissertation's batch studies as :class:`cosim.study.Study` definitions (scale out on Dask).

* :func:`friction_study` — the friction Monte Carlo of section 4.4.3 / Fig. 4-9: ChevBot 2D, each
  contact's static friction uniform in [0.1, 0.3], μ_d = 0.9 μ_s (:mod:`plants.systems.montecarlo`).
* :func:`jacobian_study` — the finite-difference Jacobian of the Table IV calibration
  (:mod:`plants.systems.calibration`): the base parameter set and one perturbed set per free
  parameter, crossed with the Table IV tests; :func:`calibration_jacobian` turns the dataset into
  the Jacobian of the log-velocities that :func:`~plants.systems.calibration.calibrate` uses.
* :func:`afam_grid_study` — the Table I uncertainty grid of the AFAM arm (seed 3.2.2, Fig. 3-5;
  4,084,101 variants in full), one KKT solve per variant through the :class:`plants.afam.AFAMArm`
  block, the same grid and order as :func:`plants.afam.analysis.uncertainty_grid`.
* :func:`power_friction_study` — ChevBot 1D friction and laser-power Monte Carlo (the sweep
  benchmark's study).

``examples/*.toml`` hold the same studies as files for ``microcosim sweep``.
"""

from __future__ import annotations

import numpy as np

from cosim.study import Delta, Final, Function, Linspace, Rate, Study, Uniform, Values

from .calibration import _PARAM_MAPS, K_FEA, MU_D_RATIO, RATE, SETTLE, TABLE_IV, WIDTH


def friction_study(n: int = 16, seed: int = 0, duration: float = 2e-3, step: float = 1e-5,
                   low: float = 0.1, high: float = 0.3, ratio: float = 0.9, **system) -> Study:
    """Fig. 4-9: ``n`` ChevBot 2D variants, μ_s of foot 11, foot 12 and the dimple each U(low, high),
    μ_d = ``ratio`` μ_s. Metrics: displacement x, y [µm] and rotation [rad] over the run."""
    return Study("chevbot_2d", {"mu_s": Uniform(low, high, target="body.mu_s", shape=(3,))},
                 method="random", n=n, seed=seed, duration=duration, step=step, options=system,
                 derived={"body.mu_d": f"{float(ratio)!r} * mu_s"},
                 metrics={"dx_um": Delta("body.x", scale=1e6), "dy_um": Delta("body.y", scale=1e6),
                          "dtheta_rad": Delta("body.theta")},
                 name="chevbot_2d_friction")


def power_friction_study(n: int = 10_000, seed: int = 0, duration: float = 1e-3, step: float = 1e-5,
                         mu=(0.2, 0.6), power=(0.2, 0.6), dt_internal: float = 2e-8) -> Study:
    """ChevBot 1D (Fig. 4-5 setting): μ_s (feet and dimple alike, μ_d = 0.825 μ_s, the Table III
    ratio) and average laser power [W] uniform. Metrics: displacement [µm] and mean velocity over
    the second half of the run [µm/s]."""
    return Study("chevbot_1d", {"mu_s": Uniform(*mu, target="body.mu_s"),
                                "P_avg": Uniform(*power, target="power.value")},
                 method="random", n=n, seed=seed, duration=duration, step=step,
                 values={"body.dt_internal": dt_internal}, derived={"body.mu_d": f"{MU_D_RATIO!r} * mu_s"},
                 metrics={"dx_um": Delta("body.x", scale=1e6),
                          "v_um_s": Rate("body.x", window=(duration / 2, None), scale=1e6)},
                 name="chevbot_1d_power_friction")


def burst_velocity(result, p):
    """Table IV velocity [m/s] of each variant: displacement over the burst period N/rate + delay."""
    x = result.batched("body.x")
    return (x[-1] - x[0]) / (p["N"] / p["rate"] + p["D"])


def jacobian_sets(p: dict, free=("G", "rate"), rel: float = 0.03) -> list[dict]:
    """The base set and one perturbed set per free parameter, perturbed by ``rel`` in the
    optimizer's coordinates (log for G and rate), as :func:`~plants.systems.calibration.calibrate`."""
    sets = [dict(p)]
    for k in free:
        to, back = _PARAM_MAPS[k][0], _PARAM_MAPS[k][1]
        s = dict(p)
        s[k] = float(back(to(p[k]) + rel))
        sets.append(s)
    return sets


def jacobian_study(p: dict | None = None, free=("G", "rate"), rel: float = 0.03, tests=(1, 2, 3, 4),
                   step: float = 1e-5, dt_internal: float = 5e-9, power: str = "mid") -> Study:
    """Grid: parameter sets (zipped: G, μ_s, rate) × Table IV tests (zipped: pulses, delay, power),
    set-major like :func:`~plants.systems.calibration.burst_velocities`. ``p`` defaults to the
    calibrated preset."""
    from .calibration import CALIBRATED
    p = dict({"G": CALIBRATED["G"], "rate": CALIBRATED["rate"], "mu_s": CALIBRATED["mu_s"]}, **(p or {}))
    sets = jacobian_sets(p, free, rel)
    rows = [TABLE_IV[i - 1] for i in tests]
    pw = {"mid": lambda r: 0.5 * (r[0] + r[1]), "low": lambda r: r[0], "high": lambda r: r[1]}[power]
    t_end = max(r[0] / s["rate"] for r in rows for s in sets) + SETTLE
    params = {
        "G": Values([s["G"] for s in sets], group="set", target=""),   # only via actuator.K
        "mu": Values([s["mu_s"] for s in sets], group="set", target="body.mu_s"),
        "rate": Values([s["rate"] for s in sets], group="set", target="laser.rate"),
        "N": Values([r[0] for r in rows], group="test", target="laser.pulses_per_burst"),
        "D": Values([r[1] for r in rows], group="test", target="laser.burst_delay"),
        "P": Values([pw(r[2]) for r in rows], group="test", target="power.value"),
    }
    st = Study("chevbot_1d", params, method="grid", duration=t_end, step=step, interval=t_end,
               options={"rate": RATE, "duty": 0.0, "width": WIDTH, "mode": 2, "P_avg": 0.4},
               values={"body.dt_internal": dt_internal},
               derived={"actuator.K": f"G * {K_FEA!r}", "body.mu_d": f"{MU_D_RATIO!r} * mu"},
               metrics={"v": Function(burst_velocity, signals=["body.x"])}, name="table_iv_jacobian")
    return st


def calibration_jacobian(frame, n_free: int, rel: float = 0.03):
    """From a :func:`jacobian_study` dataset: (log-velocities of the base set (n_tests,),
    Jacobian d log|v| / d p_internal (n_tests, n_free)) — what ``calibrate``'s ``jac`` returns."""
    v = -frame.sort_values("variant")["v"].to_numpy(float).reshape(1 + n_free, -1)
    lv = np.log(np.maximum(v, 1e-12))
    return lv[0], ((lv[1:] - lv[0]) / rel).T


def afam_grid_study(subset: dict | None = None, X=(0.0, 0.0, 0.0, 0.0), chunk_size: int = 20_000) -> Study:
    """Table I uncertainty grid of the AFAM arm at stage inputs ``X`` [m]: levels (3, 3, 3, 3, 21,
    7, 7, 7, 7) in the order a0, c0, d0, h0, l0, xc1, yc1, xc2, yc2 (4,084,101 variants); ``subset``
    maps a name to fewer levels (1 = nominal). Metric: the tip [m] (columns tip[0..2])."""
    from plants.afam import TABLE_I, AFAMParams
    from plants.afam.analysis import GRID_ORDER
    p = AFAMParams()
    params = {}
    for name in GRID_ORDER:
        bound, levels = TABLE_I[name].bound.value, TABLE_I[name].levels
        levels = int((subset or {}).get(name, levels))
        lo, hi = (getattr(p, name) - bound, getattr(p, name) + bound) if levels > 1 else (getattr(p, name),) * 2
        params[name] = Linspace(lo, hi, levels, target=f"afamarm.{name}")
    return Study("plants.afam:AFAMArm", params, method="grid", duration=1.0, step=1.0,
                 values={f"afamarm.{k}": float(v) for k, v in zip(("x1", "y1", "x2", "y2"), X)} |
                        {"afamarm.b0": p.b0},
                 metrics={"tip": Final("afamarm.tip")}, chunk_size=chunk_size,
                 name="afam_table_i_grid")
