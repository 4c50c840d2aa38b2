"""Identify the ChevBot actuator the way the rig does (seed section 4.4, eqs. 4-18 .. 4-20), then
drop the identified model back into the ChevBot diagram.

1. Experiment: a PRBS on the laser's average power (0 / 0.6 W, 2 ms bits, 127-bit period) drives
   the simulated ChevBot (5 kHz pulses, 50 % duty, Gaussian spot 800 x 600 um); the actuator
   displacement is recorded once per pulse period (200 us) with 1 % white measurement noise.
   With ``--rig`` the rig's ``hw.LaserController`` replaces the simulated laser (a drop-in: same
   ports) and the same PRBS goes over CAN to ``hw.SimulatedRig``; the fit also estimates a
   delay, which must come out as zero (the controller fires the commanded power at once).
2. Identification: the power is converted to the mean irradiance on the actuator,
   ``E = 8 P / (pi w_x w_y)`` (the inverse of ``plants.systems.chevbot.average_power``), and a
   first-order ``K / (tau s + 1)`` is fitted (:func:`cosim.ident.tfest`), with intervals.
3. Comparison with eq. 4-19 read as ``K / (tau s + 1)``: K = 0.094 um at 2e7 W/m^2 and
   tau = 1/556.8 s. Sampling once per pulse period at the pulse start sees the ripple at its low
   point, so the identified gain is the continuous one times ``2 e^-r / (1 + e^-r)``,
   ``r = T / (2 tau)`` (0.972 here); the pole is unaffected.
4. The identified model (gain corrected to the continuous mean-irradiance gain) replaces the
   actuator in ``chevbot_1d`` and the body trajectories are compared with the original's.

Run: ``python examples/identify_chevbot_actuator.py [--rig] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from cosim import DiagramBuilder, simulate
from cosim.ident import Experiment, tfest
from cosim.ident.excitation import PRBS
from cosim.ident.experiment import run_experiment
from cosim.library import Gain, TransferFunction
from plants.presets import FIRST_ORDER, TABLE_III_CTA
from plants.systems.chevbot import average_power, chevbot_1d

RATE = 5e3                                   # Hz, pulse repetition rate (Fig. 4-5 setting)
SAMPLE = 1.0 / RATE                          # one sample per pulse period
E_PER_W = 1.0 / average_power(1.0, 1.0)      # W/m^2 of mean irradiance per W of average power
K_4_19 = FIRST_ORDER["untethered"].K         # m per W/m^2 (0.094 um at 2e7 W/m^2)
TAU_4_19 = FIRST_ORDER["untethered"].tau     # s (1/556.8)


def excitation(seed: int = 1) -> PRBS:
    return PRBS(low=0.0, high=0.6, clock=2e-3, order=7, seed=seed, unit="W")


def pulse_sampling_factor(rate: float, tau: float) -> float:
    """Gain seen by samples taken at the start of each pulse (50 % duty) relative to the mean:
    the sampled state obeys ``x+ = e^{-2r} x + G E_peak (e^{-r} - e^{-2r})``, r = 1/(2 rate tau),
    whose DC gain over the mean input ``E_peak / 2`` is ``2 e^-r / (1 + e^-r)``."""
    r = 1.0 / (2.0 * rate * tau)
    return 2.0 * math.exp(-r) / (1.0 + math.exp(-r))


def experiment_simulated(duration: float = 0.25, noise: float = 0.01, seed: int = 0) -> Experiment:
    return run_experiment(chevbot_1d(rate=RATE), excitation(), drive="power", measure="actuator.d",
                          duration=duration, sample=SAMPLE, step=SAMPLE / 2, noise=noise, seed=seed)


def experiment_rig(duration: float = 0.25, noise: float = 0.01, seed: int = 0,
                   channel: str = "ident_chevbot") -> Experiment:
    """The same PRBS as power commands over CAN (``hw.LaserController``), answered by
    ``hw.SimulatedRig``; the power it reports drives the simulated laser and actuator."""
    from hw import LaserController
    from hw.simrig import SimulatedRig
    exc = excitation()
    exc.sample = SAMPLE
    # the rig block is a drop-in for the simulated laser: same ports, the PRBS drives its P_avg
    d = chevbot_1d(rate=RATE).replace("power", exc).replace("laser", LaserController(channel=channel))
    from cosim.ident.experiment import upstream_diagram
    d = upstream_diagram(d, ["actuator"]).build()
    with SimulatedRig(channel=channel):
        res = simulate(d, duration, step=SAMPLE, record=["actuator.d"], interval=SAMPLE, progress=False)
    t = res.time
    y = res.batched("actuator.d").reshape(t.size)
    if noise:
        y = y + noise * np.std(y) * np.random.default_rng(seed).standard_normal(t.size)
    return Experiment(t, exc.signal(t), y, name="rig")


def identify(exp: Experiment, delay=None) -> dict:
    """First-order fit from mean irradiance to displacement; K, tau with intervals (delta method:
    K = b0/a1, tau = 1/a1), and the continuous gain K / pulse_sampling_factor."""
    est = tfest((exp.t, exp.u * E_PER_W, exp.y), 1, 0, delay=delay,
                max_delay=5 * SAMPLE if delay == "estimate" else None)
    a1, b0 = est.theta[0], est.theta[1]
    C = est.cov[:2, :2]
    gK = np.array([-b0 / a1 ** 2, 1.0 / a1])
    se_K = float(np.sqrt(gK @ C @ gK))
    se_tau = float(est.stderr[0] / a1 ** 2)
    tq = (est.ci[0, 1] - a1) / est.stderr[0]
    K, tau = b0 / a1, 1.0 / a1
    fac = pulse_sampling_factor(RATE, tau)
    return {"est": est, "K": K, "K_ci": (K - tq * se_K, K + tq * se_K), "tau": tau,
            "tau_ci": (1.0 / est.ci[0, 1], 1.0 / est.ci[0, 0]), "tau_stderr": se_tau,
            "K_continuous": K / fac, "K_continuous_ci": ((K - tq * se_K) / fac, (K + tq * se_K) / fac),
            "sampling_factor": fac, "delay": est.delay}


def actuator_block(K: float, tau: float, k: float = TABLE_III_CTA["k_b"].value):
    """The identified ``K/(tau s + 1)`` from irradiance E to displacement d, with F = k d: the
    ports of ``plants.OptoThermalFirstOrder``, so it replaces the ChevBot's actuator."""
    b = DiagramBuilder("identified_actuator")
    b.add("tf", TransferFunction([K], [tau, 1.0], unit_in="W/m^2", unit_out="m"))
    b.add("k", Gain(k, unit_in="m", unit_out="N"))
    b.connect("tf.y", "k.u")
    b.export_input("E", "tf.u")
    b.export_output("d", "tf.y")
    b.export_output("F", "k.y")
    return b.build()


def compare_trajectories(K: float, tau: float, duration: float = 0.02, step: float = 1e-5) -> dict:
    """Body trajectory of ``chevbot_1d`` with the seed's actuator and with the identified one."""
    ref_d = chevbot_1d(rate=RATE)
    id_d = ref_d.replace("actuator", actuator_block(K, tau))
    rec = ["body.x", "actuator.d"]
    ref = simulate(ref_d, duration, step=step, record=rec, interval=1e-4, progress=False)
    idr = simulate(id_d, duration, step=step, record=rec, interval=1e-4, progress=False)
    x0 = ref.batched("body.x").reshape(-1)
    x1 = idr.batched("body.x").reshape(-1)
    d0 = ref.batched("actuator.d").reshape(-1)
    d1 = idr.batched("actuator.d").reshape(-1)
    t = ref.time
    settle = t >= 0.25 * duration
    v0 = np.polyfit(t[settle], x0[settle], 1)[0]
    v1 = np.polyfit(t[settle], x1[settle], 1)[0]
    return {"t": t, "x_ref": x0, "x_id": x1, "d_ref": d0, "d_id": d1, "v_ref": v0, "v_id": v1,
            "max_dx": float(np.max(np.abs(x1 - x0))), "travel": float(np.ptp(x0)),
            "max_dd_rel": float(np.max(np.abs(d1 - d0)) / np.max(np.abs(d0)))}


def _figure(cmp: dict, fit: dict, path: Path):
    from matplotlib.figure import Figure
    fig = Figure(figsize=(9, 6), layout="constrained")
    ax = fig.subplots(2, 1)
    ax[0].plot(cmp["t"] * 1e3, cmp["d_ref"] * 1e9, label="eq. 4-19 actuator")
    ax[0].plot(cmp["t"] * 1e3, cmp["d_id"] * 1e9, "--", label="identified actuator")
    ax[0].set_ylabel("actuator displacement [nm]")
    ax[0].legend(fontsize=8)
    ax[0].set_title(f"identified tau = {fit['tau'] * 1e3:.4f} ms "
                    f"[{fit['tau_ci'][0] * 1e3:.4f}, {fit['tau_ci'][1] * 1e3:.4f}], eq. 4-19: "
                    f"{TAU_4_19 * 1e3:.4f} ms")
    ax[1].plot(cmp["t"] * 1e3, cmp["x_ref"] * 1e9, label=f"eq. 4-19: {cmp['v_ref'] * 1e6:.4f} um/s")
    ax[1].plot(cmp["t"] * 1e3, cmp["x_id"] * 1e9, "--", label=f"identified: {cmp['v_id'] * 1e6:.4f} um/s")
    ax[1].set_ylabel("body position [nm]")
    ax[1].set_xlabel("time [ms]")
    ax[1].legend(fontsize=8)
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rig", action="store_true", help="run the experiment over CAN (hw.SimulatedRig)")
    ap.add_argument("--duration", type=float, default=0.25, help="experiment length [s]")
    ap.add_argument("--compare", type=float, default=0.02, help="trajectory comparison length [s]")
    ap.add_argument("--out", default="identify_chevbot_out", help="output folder")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    exp = experiment_rig(args.duration) if args.rig else experiment_simulated(args.duration)
    fit = identify(exp, delay="estimate" if args.rig else None)
    est = fit["est"]
    print(est.report())
    print(f"\nK/(tau s + 1) from mean irradiance to displacement ({'rig over CAN' if args.rig else 'simulation'}):")
    print(f"  tau = {fit['tau'] * 1e3:.5f} ms, {100 * est.confidence:.0f}% CI "
          f"[{fit['tau_ci'][0] * 1e3:.5f}, {fit['tau_ci'][1] * 1e3:.5f}] ms; eq. 4-19: "
          f"{TAU_4_19 * 1e3:.5f} ms ({'inside' if fit['tau_ci'][0] <= TAU_4_19 <= fit['tau_ci'][1] else 'OUTSIDE'})")
    print(f"  K (pulse-start samples) = {fit['K']:.5g} m/(W/m^2); / sampling factor {fit['sampling_factor']:.5f}"
          f" = {fit['K_continuous']:.5g} [{fit['K_continuous_ci'][0]:.5g}, {fit['K_continuous_ci'][1]:.5g}];"
          f" eq. 4-19: {K_4_19:.5g} (0.094 um at 2e7 W/m^2 -> {fit['K_continuous'] * 2e7 * 1e6:.5f} um)")
    if args.rig:
        print(f"  delay = {fit['delay'] * 1e6:.1f} us (estimated; the drop-in laser has none)")
    est.plot(out / "fit.png")
    est.bode_plot(out / "bode.png")
    cmp = compare_trajectories(fit["K_continuous"], fit["tau"], duration=args.compare)
    _figure(cmp, fit, out / "trajectories.png")
    print(f"\nChevBot with the identified actuator ({args.compare * 1e3:g} ms): body speed "
          f"{cmp['v_id'] * 1e6:.5f} um/s vs {cmp['v_ref'] * 1e6:.5f} um/s with eq. 4-19; largest position "
          f"difference {cmp['max_dx'] * 1e9:.4f} nm over a travel of {cmp['travel'] * 1e9:.3f} nm; actuator "
          f"displacement within {100 * cmp['max_dd_rel']:.3f} %")
    print(f"wrote {out / 'fit.png'}, {out / 'bode.png'}, {out / 'trajectories.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
