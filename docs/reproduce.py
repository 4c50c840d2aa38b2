"""Regenerate the generated tables of ``docs/reproduction.md`` from the models.

    python docs/reproduce.py            # recompute every table and rewrite the page
    python docs/reproduce.py --check    # recompute, exit 1 if the page is stale (CI runs this)
    python docs/reproduce.py --only table_vi serpenbot_kinematic_fit --check

Each table sits in the page between ``<!-- generated: NAME -->`` and ``<!-- end: NAME -->``; the
text around it is written by hand and quotes no number that a table here does not also give.
Numbers are rounded as printed, so a check fails only when a printed digit changes. ``fast``
tables take seconds and are checked by ``tests/test_docs_reproduction.py``; the others are
checked by the CI step ``python docs/reproduce.py --check``.
"""

from __future__ import annotations

import argparse
import functools
import logging
import re
import sys
from pathlib import Path
from typing import Callable

import numpy as np

PAGE = Path(__file__).with_name("reproduction.md")
log = logging.getLogger("microcosim.docs")


class Table:
    def __init__(self, name: str, fn: Callable[[], str], fast: bool):
        self.name, self.fn, self.fast = name, fn, fast


TABLES: dict[str, Table] = {}



def _signed(x: float, digits: int) -> str:
    """``x`` with a sign and ``digits`` decimals; a value that rounds to zero prints as +0 (no -0)."""
    return f"{round(x, digits) + 0.0:+.{digits}f}"

def _sci(x: float, digits: int = 0) -> str:
    """``x`` with ``digits`` decimals in the mantissa (typeset minus) and a plain exponent (``5e-9``)."""
    m, e = f"{x:.{digits}e}".split("e")
    return f"{_minus(m)}e{int(e)}"


def table(name: str, fast: bool = True):
    def deco(fn):
        TABLES[name] = Table(name, fn, fast)
        return fn
    return deco


def md_table(header: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


# ----------------------------------------------------------------------------------- tables
@table("table_vi")
def _table_vi() -> str:
    """ETA resonances from eqs. 5-4, 5-5, 5-7 with Table V as printed (decision D7)."""
    from plants.eta import PRESET_LEFT, PRESET_RIGHT, beam_inertia, resonance_frequency, serpentine_ky
    from plants.presets import TABLE_VI
    rows = []
    for side, P in (("left", PRESET_LEFT), ("right", PRESET_RIGHT)):
        pub = TABLE_VI[side].value / 1e3
        inertia = beam_inertia(P["t_b"], P["h"])
        ky = float(serpentine_ky(P["E"], inertia, inertia, P["l_o"], P["l_p"], P["N"]))
        f = float(resonance_frequency(ky, P["m"], P["N_s"]))
        rows.append([side, TABLE_VI[side].printed, f"{f / 1e3:.2f} kHz", f"{ky:.4f} N/m", f"{f / 1e3 / pub:.2f}"])
    return md_table(["leg", "Table VI (paper)", "eqs. 5-5, 5-7 with Table V", "k_y", "ratio"], rows)


@table("serpenbot_kinematic_fit")
def _serpenbot_fit() -> str:
    """The kinematic SerpenBot fit (6-8, 6-9) to the three published design-28 numbers."""
    from plants.systems.serpenbot import DEG, calibrate_kinematic
    c = calibrate_kinematic()
    m, h, d29 = c["model"], c["held_out"], c["design29"]
    rows = [
        ["K_l (left, right)", "—", f"{c['K_l'][0]:.3e}, {c['K_l'][1]:.3e} m/(s·W)", "—"],
        ["ζ", "—", f"{c['zeta']:.3f}", "—"],
        ["v, 1000 Hz (fitted)", "68 µm/s", f"{m['v_forward'] * 1e6:.3f} µm/s",
         f"{_signed((m['v_forward'] - 68e-6) * 1e6, 3)} µm/s"],
        ["ω, 600 Hz (fitted)", "+3.8 °/s", f"{m['omega_left'] / DEG:+.3f} °/s",
         f"{_signed(m['omega_left'] / DEG - 3.8, 3)} °/s"],
        ["ω, 1700 Hz (fitted)", "−2.3 °/s", f"{m['omega_right'] / DEG:+.3f} °/s",
         f"{_signed(m['omega_right'] / DEG + 2.3, 3)} °/s"],
        ["**held out** ω, 1000 Hz", "0 (straight)", f"{h['omega_forward'] / DEG:+.3f} °/s",
         f"turn radius {abs(m['v_forward'] / h['omega_forward']) * 1e3:.1f} mm"],
        ["**held out** v, design 29, 1100 Hz", "−57 µm/s", f"{h['v_backward'] * 1e6:.1f} µm/s",
         f"{h['error'] * 1e6:+.1f} µm/s ({h['rel_error'] * 100:+.0f} %)"],
        ["not fitted: ω design 29, 2000 / 700 Hz", "2.3–3.8 °/s",
         f"{d29['omega_left'] / DEG:+.2f} / {d29['omega_right'] / DEG:+.2f} °/s", "—"],
    ]
    return md_table(["quantity", "measured", "model", "residual"], rows)


@table("serpenbot_dynamic_fit", fast=False)
def _serpenbot_dynamic_fit() -> str:
    """The dynamic SerpenBot's heat gain fitted to the forward speed (calibrate_dynamic, ~12 s)."""
    from plants.systems.serpenbot import DEG, DYNAMIC_CALIBRATED, ETA_SIZE, FIT_TARGETS, calibrate_dynamic
    c = calibrate_dynamic(P_avg=DYNAMIC_CALIBRATED["P_avg"], adhesion=DYNAMIC_CALIBRATED["adhesion"],
                          target=FIT_TARGETS["v_forward"])
    target = FIT_TARGETS["v_forward"] * 1e6
    grid = ", ".join(f"{g:g}: {v * 1e6:.3g}" for g, v in zip(c["grid"], c["grid_speed"]))
    turns = f"{abs(FIT_TARGETS['omega_right']) / DEG:g}–{abs(FIT_TARGETS['omega_left']) / DEG:g} °/s"
    rows = [
        ["forward speed on the heat-gain grid (gain: µm/s)", "—", grid, "—"],
        ["heat_gain (fit)", "—", f"{c['heat_gain']:.2f} (preset {DYNAMIC_CALIBRATED['heat_gain']:g}): a heated "
         f"square {np.sqrt(c['heat_gain']):.1f}× wider than the {ETA_SIZE[0] * 1e6:g} µm ETA square", "—"],
        [f"v, {DYNAMIC_CALIBRATED['P_avg']:g} W, spot on the body centre (fitted)", f"{target:g} µm/s",
         f"{c['v_forward'] * 1e6:.2f} µm/s",
         _minus(f"{c['residual'] * 1e6:+.2f} µm/s ({c['rel_residual'] * 100:+.2f} %)")],
        ["**held out** ω, spot on the left leg", f"{turns} (frequency steering)",
         _minus(f"{c['omega_left_leg_spot'] / DEG:+.1f} °/s"), "scale check only"],
        ["**held out** ω, spot on the right leg", f"{turns} (frequency steering)",
         _minus(f"{c['omega_right_leg_spot'] / DEG:+.1f} °/s"), "scale check only"],
    ]
    return md_table(["quantity", "measured", "model", "residual"], rows)


@table("serpenbot_setting")
def _serpenbot_setting() -> str:
    """Derived numbers of the SerpenBot setting (spot, ETA regions, heat block), closed forms."""
    from plants.presets import lumped_thermal_values
    from plants.systems.serpenbot import BODY, ETA_SIZE, LEFT_LEG, SPOT, THICKNESS, leg_powers
    th = lumped_thermal_values()
    tau = th["rho"] * th["c"] * THICKNESS / th["h"]
    P = leg_powers(0.1)
    rows = [["spot (circle with the area of the rig's 800 × 600 µm spot), 1/e² diameter", f"{SPOT[0] * 1e6:.1f} µm"],
            ["body (6.1) / heated ETA square (our estimate)",
             f"{BODY[0] * 1e6:g} × {BODY[1] * 1e6:g} µm / {ETA_SIZE[0] * 1e6:g} × {ETA_SIZE[1] * 1e6:g} µm"],
            ["ETA centres in body coordinates (left = +y)",
             f"({_minus(f'{LEFT_LEG[0] * 1e6:g}')}, ±{LEFT_LEG[1] * 1e6:g}) µm"],
            ["power on each ETA, 0.1 W, spot on the body centre", f"{P[1] * 1e3:.3f} / {P[2] * 1e3:.3f} mW"],
            ["heat block (6-1): τ = ρ c t / h, steady gain (1 − R)/h",
             f"{tau * 1e3:.2f} ms, {_sci((1 - th['R']) / th['h'], 1)} K per W/m²"]]
    return md_table(["setting", "value"], rows)


@table("serpenbot_published", fast=False)
def _serpenbot_published() -> str:
    """Every published SerpenBot number next to the printed and calibrated models (one batched
    dynamic runs, the rest closed forms; the calibrated dynamic model's numbers are
    those of the serpenbot_dynamic_fit table)."""
    from cosim import simulate
    from plants.eta import PRESET_LEFT, PRESET_RIGHT, beam_inertia, eta_poles, resonance_frequency, serpentine_ky
    from plants.presets import FIRST_ORDER, TABLE_VI, lumped_thermal_values
    from plants.serpenbot import G, TABLE_VIII, LegSpeeds, SerpenBotDynamics, equal_speed_frequency
    from plants.systems.serpenbot import (CALIBRATED, DEG, DYNAMIC_CALIBRATED, ETA_SIZE, FIT_TARGETS, HELD_OUT,
                                          LEFT_LEG, LEG_ADHESION, RIGHT_LEG, THICKNESS, calibrate_kinematic,
                                          kinematic_rates, mean_rates, serpenbot)

    def deg(w):
        return _minus(f"{w / DEG:+.2f} °/s")

    def um(v, d=1):
        return _minus(f"{round(v * 1e6, d) + 0.0:.{d}f} µm/s")

    # --- ETA (Table VI, Fig. 5-3)
    legs = {}
    for side, P in (("left", PRESET_LEFT), ("right", PRESET_RIGHT)):
        inertia = beam_inertia(P["t_b"], P["h"])
        ky = float(serpentine_ky(P["E"], inertia, inertia, P["l_o"], P["l_p"], P["N"]))
        legs[side] = (ky, float(resonance_frequency(ky, P["m"], P["N_s"])), P, TABLE_VI[side].value)
    th = lumped_thermal_values()
    tau_serp = th["rho"] * th["c"] * THICKNESS / th["h"]
    tau_419 = FIRST_ORDER["untethered"].tau
    poles = {s: np.ravel(eta_poles(ky, P["m"], P["N_s"], 0.05, tau_th=tau_serp)) for s, (ky, _, P, _) in legs.items()}
    f_l, f_r = legs["left"][1], legs["right"][1]
    ratio = [f / pub for _, f, _, pub in legs.values()]
    mass = [r * r for r in ratio]

    # --- dynamic model: one batched run (printed, adhesion, calibrated, Table VIII frequencies)
    rear = (LEFT_LEG[0], 0.0)
    none, adh, cal = (0.0, 0.0, 0.0), LEG_ADHESION, DYNAMIC_CALIBRATED["heat_gain"]
    cases = ([(0.1, (0, 0), none, 1.0, 1e3), (0.2, (0, 0), none, 1.0, 1e3)]
             + [(p, (0, 0), adh, 1.0, 1e3) for p in (0.07, 0.1, 0.2)]
             + [(0.2, rear, adh, 1.0, 1e3), (0.2, LEFT_LEG, adh, 1.0, 1e3), (0.2, RIGHT_LEG, adh, 1.0, 1e3)])
    steer = [600.0, 1000.0, 1700.0, 1100.0, 2000.0, 700.0]
    area = ETA_SIZE[0] * ETA_SIZE[1]

    def batch(cases):
        # one batch per repetition rate set: pulse edges of every instance split the shared master
        # step, so instances with other rates would perturb the 1 kHz ones (as examples/repro_serpenbot.py)
        vals = {"power.value": [c[0] for c in cases], "spot.value": [c[1] for c in cases],
                "body.adhesion": [c[2] for c in cases], "heat_L.A_l": [c[3] * area for c in cases],
                "heat_R.A_l": [c[3] * area for c in cases], "laser.rate": [c[4] for c in cases]}
        res = simulate(serpenbot(), 0.03, step=1e-5, n=len(cases), values=vals,
                       record=["body.x", "body.y", "body.phi", "eta_L.F"], interval=1e-5, progress=False)
        return res, *mean_rates(res, "body", settle=0.015)

    res, v, w = batch(cases)
    adh_sweep = [1e-9, 3e-9, 1e-8, 3e-8]
    _, v_adh, _ = batch([(0.1, (0, 0), (0.0, a, a), g, 1e3) for g in (1.0, cal) for a in adh_sweep])
    _, _, w_steer = batch([(0.2, rear, adh, 1.0, f) for f in steer])
    fine = simulate(serpenbot(adhesion=adh), 0.03, step=2.5e-6, record=["body.x", "body.y", "body.phi"],
                    interval=2.5e-6, progress=False)
    step_dev = abs(float(mean_rates(fine, "body", settle=0.015)[0][0]) / v[3] - 1) * 100
    F_eta = float(np.abs(res["eta_L.F"][:, 0]).max())
    body = SerpenBotDynamics
    weight = (float(body.m1.start) + float(np.sum(body.m2.start))) * G
    grip = float(body.mu_s.start) * weight * float(body.load_share.start[1])   # gravity-only limit, left leg
    ws = w_steer / DEG

    # --- kinematic model: closed form of 6-8/6-9
    d28, d29 = TABLE_VIII[28], TABLE_VIII[29]
    # LegSpeeds defaults: K_l is not printed (6-9's gain is empirical), its default only sets the scale
    K0, z0 = tuple(LegSpeeds.K_l.start), float(LegSpeeds.zeta.start[0])
    v28_0, _ = kinematic_rates(28, d28["forward"], K0, z0)
    v29_0, _ = kinematic_rates(29, d29["backward"], K0, z0)
    s = FIT_TARGETS["v_forward"] / v28_0                               # K_l scaled to 68 µm/s forward
    Ks = (K0[0] * s, K0[1] * s)
    v29_s, w29_s = kinematic_rates(29, d29["backward"], Ks, z0)
    _, wl_s = kinematic_rates(28, d28["left"], Ks, z0)
    _, wr_s = kinematic_rates(28, d28["right"], Ks, z0)
    _, w28_s = kinematic_rates(28, d28["forward"], Ks, z0)
    f_eq = [equal_speed_frequency(*d["f_n"], zeta=z0) for d in (d28, d29)]
    c = calibrate_kinematic()
    zc = CALIBRATED["zeta"]
    _, w29_c = kinematic_rates(29, d29["backward"], CALIBRATED["K_l"], zc)
    tl, tr = FIT_TARGETS["omega_left"], FIT_TARGETS["omega_right"]
    h = c["held_out"]
    decades = np.log10(min(f_l, f_r) / max(max(d28["left"], d28["right"]), max(d29["left"], d29["right"])))

    p_dyn = (f"dynamic, gravity only: {um(v[0], 3)} (0.1 W), {um(v[1], 3)} (0.2 W) — vibrates in place. "
             f"Dynamic with leg adhesion {_sci(adh[1])} N: " + " / ".join(f"{x * 1e6:.1f}" for x in v[2:5])
             + f" µm/s at 0.07 / 0.1 / 0.2 W ({um(v[5])} at 0.2 W with the spot on the rear centre). "
             f"Kinematic: {um(v28_0, 3)} with the uncalibrated default K_l = {_sci(K0[0])} m/(s·W)")
    rows = [
        ["dynamic model: step", "—", f"h = 1e-5 s; h = 2.5e-6 s changes the speed (leg adhesion, 0.1 W, centre) by "
         f"{step_dev:.1f} %", "—", "speed and turn rate over 15–30 ms of a 30 ms run (the thermal transient has "
         "settled)"],
        ["dynamic model: forward speed vs leg adhesion (0.1 W, centre)", "—",
         "printed heat gain: " + ", ".join(f"{_sci(a)} N: {_minus(f'{x * 1e6:.1f}')}"
                                           for a, x in zip(adh_sweep, v_adh[:4])) + " µm/s",
         f"heat gain {cal:g}: " + ", ".join(f"{_sci(a)} N: {_minus(f'{x * 1e6:.1f}')}"
                                            for a, x in zip(adh_sweep, v_adh[4:])) + f" µm/s (fit at {_sci(adh[1])} N)",
         "the text blames surface forces but gives no value; the adhesion is our choice, not a fit"],
        ["Table VI ETA resonance", f"{TABLE_VI['left'].printed} (left), {TABLE_VI['right'].printed} (right)",
         f"{f_l / 1e3:.2f} / {f_r / 1e3:.2f} kHz (k_y = {legs['left'][0]:.4f} / {legs['right'][0]:.4f} N/m)",
         "— (not fitted)",
         f"decision D7: 5-5/5-7 with Table V give {ratio[0]:.1f}×/{ratio[1]:.1f}× the printed values and "
         f"{(f_r - f_l) / 1e3:.1f} kHz apart instead of "
         f"{(TABLE_VI['right'].value - TABLE_VI['left'].value) / 1e3:.1f} kHz; matching needs masses "
         f"{mass[0]:.1f}× / {mass[1]:.1f}× Table V (no single factor), and the Table V masses are implausible "
         "in µg (`plants/eta.py`). The printed model cannot reach Table VI."],
        ["Fig. 5-3 poles", "figure missing (text: longer l_o moves the complex pair towards the imaginary axis)",
         f"{_sci(poles['left'][0].real, 3)} ± {_sci(abs(poles['left'][0].imag), 3)}j rad/s (left), "
         f"{_sci(poles['right'][0].real, 3)} ± {_sci(abs(poles['right'][0].imag), 3)}j (right), ζ = 0.05; "
         f"thermal pole {_minus(f'{-1 / tau_serp:.1f}')} rad/s (SerpenBot heat block, τ = {tau_serp * 1e3:.2f} ms) or "
         f"{_minus(f'{-1 / tau_419:.1f}')} rad/s (4-19)", "—",
         "only the trend can be checked (tested in `tests/test_plants_eta.py`); ζ is not printed (0.05 from "
         "decision D5)."],
        ["Forward speed, design 28, 1000 Hz", f"{FIT_TARGETS['v_forward'] * 1e6:g} µm/s", p_dyn,
         f"kinematic {um(c['model']['v_forward'], 3)}; dynamic (heat gain {cal:g}): the dynamic fit table below",
         f"gravity-only friction (~{_sci(grip)} N per leg) is ~{_sci(F_eta / grip)}× below the ETA forces "
         f"(up to ~{_sci(F_eta)} N): the legs slide back and forth, no net step. The text blames surface forces; "
         f"with leg adhesion the model walks, but {FIT_TARGETS['v_forward'] * 1e6:g} µm/s at 0.1 W needs "
         f"{cal:g}× the printed heat gain. 6-9's K_l is empirical and not printed, so the kinematic speed is "
         "not a prediction."],
        ["Backward speed, design 29, 1100 Hz", f"{abs(HELD_OUT['v_backward']) * 1e6:g} µm/s",
         f"kinematic {um(v29_0, 3)} (uncalibrated default K_l). Printed 6-9 (ζ = {z0:g}) with only K_l scaled to "
         f"{FIT_TARGETS['v_forward'] * 1e6:g} µm/s forward: {um(v29_s)}. Dynamic: no design-29 legs (the "
         "dynamic model has the Table V legs only)",
         f"**held out**: {um(h['v_backward'])} ({abs(h['rel_error']) * 100:.0f} % too "
         f"{'fast' if abs(h['v_backward']) > abs(HELD_OUT['v_backward']) else 'slow'})",
         "the fit uses design 28 only; the same \\|K_l\\| and ζ for design 29 is an assumption (same body, "
         "different legs, 5.4)."],
        ["Turn rates", "2.3 and 3.8 °/s (assignment not printed; we read 3.8 = design 28's small-radius left "
         "turn at 600 Hz, 2.3 = its large-radius right turn at 1700 Hz)",
         f"printed 6-9 (ζ = {z0:g}) with K_l scaled to {FIT_TARGETS['v_forward'] * 1e6:g} µm/s: {deg(wl_s)} at "
         f"600 Hz, {deg(wr_s)} at 1700 Hz ({wl_s / tl:.0f}× / {wr_s / tr:.0f}× too fast). Dynamic, frequency "
         f"steering (0.2 W, rear centre): \\|ω\\| ≤ {np.abs(ws).max():.2f} °/s at all six Table VIII "
         f"frequencies (" + ", ".join(f"{f:g} Hz: {_minus(f'{x:+.2f}')}" for f, x in zip(steer, ws)) + " °/s). "
         f"Dynamic, selective irradiation (leg adhesion, 0.2 W): {deg(w[6])} (spot on the left leg), "
         f"{deg(w[7])} (right leg)",
         f"kinematic: {deg(c['model']['omega_left'])} (600 Hz, fit), {deg(c['model']['omega_right'])} (1700 Hz, "
         f"fit); design 29 (not fitted): {deg(c['design29']['omega_left'])} at 2000 Hz, "
         f"{deg(c['design29']['omega_right'])} at 700 Hz. Dynamic calibrated, **held out**: "
         "the dynamic fit table below (spot on one leg; the measured rates are from frequency steering)",
         f"with ζ = {z0:g} the resonant leg is {1 / (2 * z0):.0f}× faster than the other at its resonance, so "
         f"turns are far too fast relative to straight speed; the fit moves ζ to {zc:g} (no resonance peak "
         f"left). The dynamic model's legs resonate at {f_l / 1e3:.0f}/{f_r / 1e3:.0f} kHz, {decades:.1f} "
         "decades above the highest Table VIII frequency, so the repetition rate cannot steer it."],
        ["Table VIII steering", "28: fwd 1000, left 600, right 1700 Hz; 29: back 1100, left 2000, right 700 Hz",
         f"kinematic, by our reading of Table VIII: left/right signs at the printed frequencies reproduced (by "
         f"construction of the reading); straight only at {f_eq[0]:.0f} Hz (28) / {f_eq[1]:.0f} Hz (29) — at "
         f"1000 Hz design 28 turns {'right' if w28_s < 0 else 'left'} ({deg(w28_s)} when scaled to "
         f"{FIT_TARGETS['v_forward'] * 1e6:g} µm/s), at 1100 Hz design 29 turns "
         f"{'left' if w29_s > 0 else 'right'} ({deg(w29_s)}). Dynamic: none (see above)",
         f"kinematic: {deg(h['omega_forward'])} at 1000 Hz (held out; radius "
         f"{abs(c['model']['v_forward'] / h['omega_forward']) * 1e3:.1f} mm), {deg(w29_c)} for design 29 at "
         "1100 Hz",
         "6-9 with equal gains makes the legs equally fast between the resonances at "
         "√(2(1 − 2ζ²)/(f_nL⁻² + f_nR⁻²)), not at the printed forward frequencies."],
    ]
    return md_table(["published", "paper", "printed model", "calibrated (fit)", "why they differ"], rows)


@table("solarpede_fig_3_10")
def _solarpede() -> str:
    """Fig. 3-10 trends of the SolarPede crawler (trot, 0.2 s runs)."""
    from plants.systems.solarpede import travel_speed
    T = 0.2

    def fmt(xs, v, unit):
        return ", ".join(f"{x:g}{unit}: {s * 1e6:.1f}" for x, s in zip(xs, v))

    V = [0.5, 1.0, 2.0, 3.0, 5.0, 8.0]
    _, vv = travel_speed(T, n=len(V), values={"volts.value": V})
    f = [5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 400.0]
    _, vf = travel_speed(T, n=len(f), values={"freq.value": f})
    mu = np.array([0.1, 0.2, 0.4, 0.8, 1.6])
    _, vm = travel_speed(T, n=len(mu), values={"robot.mu_s": mu, "robot.mu_d": 0.825 * mu})
    _, vp = travel_speed(T, n=3, mode="conveyor", signal="robot.p", values={"robot.M_p": [1e-9, 1e-8, 1e-7]})
    def trend(v):
        d = np.diff(v)
        return "increasing" if (d > 0).all() else ("decreasing" if (d < 0).all() else "not monotonic")

    rows = [["a) voltage (50 Hz)", fmt(V, vv, " V"),
             f"{trend(vv)}; v(8 V)/v(5 V) = {vv[-1] / vv[-2]:.2f} (V² gives 2.56)"],
            ["b) frequency (5 V)", fmt(f, vf, " Hz"),
             f"{trend(vf)}; step per cycle {vf[3] / f[3] * 1e6:.2f} µm at 50 Hz, "
             f"{vf[-1] / f[-1] * 1e6:.2f} µm at 400 Hz"],
            ["c) friction μ_s (μ_d = 0.825 μ_s)", fmt(mu, vm, ""), trend(vm)],
            ["conveyor payload (1, 10, 100 µg)", fmt([1, 10, 100], vp, " µg"),
             "moves against the crawler's direction" if (np.sign(vp) == -np.sign(vv[4])).all()
             else "same direction as the crawler"]]
    return md_table(["Fig. 3-10 panel", "speed [µm/s]", "trend"], rows)


# ----------------------------------------------------------------------------------- ChevBot, Table IV
def _um(q) -> str:
    """A printed Table IV cell with the micro sign (``21.8 um/s`` -> ``21.8 µm/s``)."""
    return q.printed.replace("um", "µm")


@functools.lru_cache(maxsize=None)
def _burst(G: float, rate: float, contact: str = "clamp", restitution: float = 0.0):
    """Velocities [m/s] (negative = backward) of the four Table IV tests, μ_s of the caption (one
    batched run; cached, the calibration and lift-off tables share the calibrated run)."""
    from plants.systems.calibration import MU_S, burst_velocities
    extra = {"body.restitution": restitution} if contact == "flight" else None
    return burst_velocities([G], [MU_S], rate=[rate], contact=contact, extra=extra)[0]


def _minus(text: str) -> str:
    """Typeset a formatted number's minus sign (``-0.1`` -> ``−0.1``)."""
    return text.replace("-", "−")


def _direction(v) -> str:
    return "backward" if v < 0 else "forward"


@table("chevbot_table_iv")
def _chevbot_table_iv() -> str:
    """Table IV as printed next to the printed 1D model (G = 1, 5 kHz, 20 ns pulses, mid power)."""
    from plants.presets import TABLE_IV
    from plants.systems.calibration import RATE
    v = _burst(1.0, RATE)
    rows = []
    for (i, t), vi in zip(TABLE_IV.items(), v):
        meas = t["measured"].value
        period = t["pulses"].value / RATE + t["burst_delay"].value
        rows.append([i, t["pulses"].printed, t["burst_delay"].printed,
                     f"{t['power_min'].printed_number:g}–{t['power_max'].printed}", _um(t["measured"]),
                     _um(t["simulated_1d"]), f"{abs(vi) * 1e6:.3f} µm/s ({_direction(vi)})",
                     f"{meas / abs(vi):.0f}×", f"{meas * period * 1e6:.1f} µm"])
    return md_table(["test", "pulses", "delay", "power", "measured", "thesis 1D sim", "printed model (ours)",
                     "measured / ours", "measured × burst period"], rows)


@table("chevbot_lumped_vs_fea")
def _chevbot_lumped_vs_fea() -> str:
    """Steady actuator displacement at the FEA irradiance: the lumped Table II chain (4-2, 4-3, 4-4
    corrected; plants.thermal / plants.cta defaults) against the FEA gain of eq. 4-19 (closed forms)."""
    from plants.cta import CTA, displacement, elongation
    from plants.presets import FEA_IRRADIANCE, FIRST_ORDER, lumped_thermal_values
    th = lumped_thermal_values()
    E = FEA_IRRADIANCE.value
    dT = (1 - th["R"]) * th["A_l"] / (th["h"] * th["A_r"]) * E
    d_lumped = float(displacement(elongation(dT, float(CTA.alpha.start), float(CTA.L.start)), float(CTA.L.start),
                                  float(CTA.theta.start)))
    d_fea = FIRST_ORDER["untethered"].K * E
    rows = [[f"{_sci(E)} W/m² ({FEA_IRRADIANCE.source})", f"{dT:.0f} K → {d_lumped * 1e6:.2f} µm",
             f"{d_fea * 1e6:.3f} µm", f"{d_lumped / d_fea:.0f}×"]]
    return md_table(["steady state at", "lumped Table II chain (ΔT → d)", "FEA gain (4-19)", "lumped / FEA"], rows)


def _fit_rows(v, fit):
    """Rows of a Table IV fit: the fitted tests first, then the held-out ones (error in bold)."""
    from plants.presets import TABLE_IV
    rows = []
    for i in [i for i in TABLE_IV if i in fit] + [i for i in TABLE_IV if i not in fit]:
        meas, model = TABLE_IV[i]["measured"].value, abs(v[i - 1])
        err = _minus(f"{(model / meas - 1) * 100:+.1f} %")
        rows.append([f"test {i} ({'fitted' if i in fit else 'held out'})", _um(TABLE_IV[i]["measured"]),
                     f"{model * 1e6:.1f} µm/s ({_direction(v[i - 1])})", err if i in fit else f"**{err}**"])
    return rows


@table("chevbot_calibration", fast=False)
def _chevbot_calibration() -> str:
    """The calibrated variant (plants.systems.calibration.CALIBRATED, a fit) on all four tests."""
    from plants.systems.calibration import CALIBRATED
    fit = CALIBRATED["fit_tests"]
    rows = _fit_rows(_burst(CALIBRATED["G"], CALIBRATED["rate"]), fit)
    head = (f"calibrated: G = {CALIBRATED['G']:g}, rate = {CALIBRATED['rate']:g} Hz, "
            f"μ_s = {CALIBRATED['mu_s']:g}")
    return md_table([f"fit on tests {' and '.join(map(str, fit))}", "measured", head, "error"], rows)


@table("chevbot_calibration_3", fast=False)
def _chevbot_calibration_3() -> str:
    """The stored three-parameter fit (plants.systems.calibration.CALIBRATED_3) on all four tests; the
    fit itself (~5 min) is not rerun here, its stored result is evaluated."""
    from plants.systems.calibration import CALIBRATED_3, burst_velocities
    c = CALIBRATED_3
    v = burst_velocities([c["G"]], [c["mu_s"]], rate=[c["rate"]])[0]
    fit = c["fit_tests"]
    rows = _fit_rows(v, fit)
    head = f"stored fit: G = {c['G']:g}, rate = {c['rate']:g} Hz, μ_s = {c['mu_s']:g}"
    return md_table([f"fit on tests {', '.join(map(str, fit))}", "measured", head, "error"], rows)


@table("chevbot_liftoff", fast=False)
def _chevbot_liftoff() -> str:
    """Clamped vs flight contacts with the calibrated parameters, and the printed Fig. 4-5 setting."""
    from cosim import simulate
    from plants.systems.calibration import CALIBRATED
    from plants.systems.chevbot import chevbot_1d, mean_velocity
    G, rate = CALIBRATED["G"], CALIBRATED["rate"]

    def fig_4_5(contact):
        r = simulate(chevbot_1d(contact=contact), 0.04, step=1e-5, record=["body.x"], progress=False)
        return float(mean_velocity(r, settle=0.02)[0])

    f_clamp, f_flight = fig_4_5("clamp"), fig_4_5("flight")
    same = abs(f_flight / f_clamp - 1) < 1e-9
    rows = []
    for label, args, f in (("clamped normal force (as printed)", ("clamp",), _minus(f"{f_clamp * 1e6:.4f} µm/s")),
                           ("flight, plastic landing (e = 0)", ("flight", 0.0),
                            _minus(f"{f_flight * 1e6:.4f}") + (" (identical)" if same else "")),
                           ("flight, e = 0.5", ("flight", 0.5), "—")):
        v = np.abs(_burst(G, rate, *args)) * 1e6
        rows.append([label, f"{v[0]:.1f} µm/s"] + [f"{x:.1f}" for x in v[1:]] + [f"{v[0] / v[3]:.2f}", f])
    return md_table(["model", "test 1", "test 2", "test 3", "test 4", "test 1 / test 4",
                     "Fig. 4-5 (printed, no lift-off)"], rows)


@table("chevbot_fig_4_5", fast=False)
def _chevbot_fig_4_5() -> str:
    """Fig. 4-5: the printed 1D model's steady velocity (20-40 ms of a 40 ms run), its sensitivity to
    the master step and the body's sub-step, and the unfiltered square-wave reading (decision D6)."""
    from cosim import simulate
    from plants.chevbot import TABLE_III_1D
    from plants.systems.chevbot import chevbot_1d, mean_velocity

    def run(step, n=1, values=None, physics="identified"):
        r = simulate(chevbot_1d(physics=physics), 0.04, step=step, n=n, values=values,
                     record=["body.x", "body.liftoff", "body.F", "body.normal"], progress=False)
        return mean_velocity(r, settle=0.02) * 1e6, r

    subs = np.array([2.5e-9, 5e-9, 10e-9, 20e-9])
    v_sub, r = run(1e-5, n=subs.size, values={"body.dt_internal": subs})
    v10 = float(v_sub[1])                    # 5 ns is the body's default sub-step
    late = r.time >= 0.02
    F = r["body.F"][late, 1]
    ripple = float((F.max() - F.min()) / (F.max() + F.min())) * 100
    grip = TABLE_III_1D["mu_s"] * r["body.normal"][late, 1, 0]      # static friction limit, feet
    creep = v10 * 1e-6 / 5e3 * 1e9                                       # nm per drive cycle
    v5 = float(run(5e-6)[0][0])
    spread = float(np.abs(v_sub / v10 - 1).max()) * 100
    v_raw, r_raw = run(1e-5, physics="unfiltered")
    lift = r_raw["body.liftoff"]
    lifted = float(lift[:, 0].max(axis=-1).mean()) * 100
    rows = [["paper (Simulink, 1D model)", "−55.59 µm/s (backward)"],
            ["printed model, through the identified lag (eq. 4-19, K/(τs+1), τ = 1.796 ms), 5 kHz square wave "
             "of peak 1.74e7 W/m², h = 10 µs",
             f"**{_minus(f'{v10:.3f}')} µm/s** ({_direction(v10)}), mean over 20–40 ms"],
            ["same, master step h = 5 µs", _minus(f"{v5:.4f} µm/s")],
            ["same, body sub-step " + " / ".join(f"{x * 1e9:g}" for x in subs) + " ns",
             " / ".join(_minus(f"{x:.4f}") for x in v_sub) + f" µm/s (spread {spread:.1f} %)"],
            ['printed model, raw square-wave force k_b·K·E (no thermal lag, `physics="unfiltered"`)',
             f"{_minus(f'{float(v_raw[0]):.0f}')} µm/s ({_direction(float(v_raw[0]))}); a contact lifts off in "
             f"{lifted:.1f} % of the steps"],
            ["why (through the lag, 20–40 ms): actuator force, ripple, feet's static friction limit μ_s N",
             f"{F.mean() * 1e6:.1f} µN ± {ripple:.1f} %; {grip.mean() * 1e6:.3f} µN; "
             f"creep {_minus(f'{creep:.3f}')} nm per 5 kHz cycle"]]
    return md_table(["", "value"], rows)


@table("chevbot_fig_4_6", fast=False)
def _chevbot_fig_4_6() -> str:
    """Fig. 4-6 trends of the printed 2D model (2 ms, the Fig. 4-5 drive), as asserted by
    tests/test_systems_chevbot.py::test_fig_4_6_trends_2d."""
    from cosim import simulate
    from plants.systems.chevbot import chevbot_2d
    mus = np.array([[0.1, 0.1, 0.1], [0.3, 0.3, 0.3], [0.3, 0.15, 0.3], [0.3, 0.25, 0.3]])
    r = simulate(chevbot_2d(), 2e-3, step=1e-5, n=len(mus), values={"body.mu_s": mus, "body.mu_d": 0.9 * mus},
                 record=["body.x", "body.theta"], interval=1e-4, progress=False)
    dx = (r["body.x"][-1] - r["body.x"][0]).ravel()
    th = r["body.theta"][-1].ravel()
    radius = np.abs(dx[2:] / th[2:]) * 1e6

    def yes(ok):
        return "yes" if ok else "**no**"

    from plants.chevbot import TABLE_III_2D as T2
    point = T2["m11"] * T2["r11"] ** 2 + T2["m12"] * T2["r12"] ** 2
    rows = [["higher friction → faster",
             f"{yes(abs(dx[1]) > abs(dx[0]))}: {dx[0] * 1e6:.4f} µm (μ = 0.1) vs {dx[1] * 1e6:.4f} µm (μ = 0.3) "
             "in 2 ms"],
            ["larger imbalance → smaller turn radius",
             f"{yes(radius[0] < radius[1])}: feet μ 0.3/0.15 → radius {radius[0]:.0f} µm; "
             f"0.3/0.25 → {radius[1]:.0f} µm"],
            ["symmetric friction → straight",
             rf"{yes(abs(th[:2]).max() < 1e-7)} (\|θ\| ≤ {_sci(abs(th[:2]).max())} rad after 2 ms)"],
            ["(Table III) printed inertia I vs the feet as point masses m₁₁r₁₁² + m₁₂r₁₂²",
             f"{_sci(T2['I'], 1)} vs {_sci(point, 1)} kg m² ({np.log10(point / T2['I']):.1f} decades below)"]]
    return md_table(["claim in the text", "printed 2D model (ours, 2 ms, same drive as Fig. 4-5)"], rows)


@table("chevbot_fig_4_9", fast=False)
def _chevbot_fig_4_9() -> str:
    """Fig. 4-9: the friction Monte Carlo of ``microcosim run chevbot_2d --n 16`` (μ uniform in 0.1-0.3 per
    contact, seed 0, 2 ms): how far and in which direction the printed 2D model's instances travel."""
    from cosim import simulate
    from plants.systems.chevbot import chevbot_2d
    from plants.systems.montecarlo import friction_samples
    n = 16
    r = simulate(chevbot_2d(), 2e-3, step=1e-5, n=n, values=friction_samples(n, seed=0),
                 record=["body.x", "body.y", "body.theta"], interval=1e-4, progress=False)
    dx = (r.batched("body.x")[-1] - r.batched("body.x")[0]).ravel()
    dy = (r.batched("body.y")[-1] - r.batched("body.y")[0]).ravel()
    ang = np.degrees(np.arctan2(dy, dx))
    dist = np.hypot(dx, dy) * 1e9
    th = np.degrees(r.batched("body.theta")[-1].ravel())

    def span(a, d=1):
        return f"{_minus(f'{a.min():+.{d}f}')} … {_minus(f'{a.max():+.{d}f}')}"

    rows = [[f"{n} instances, 2 ms, seed 0", f"{span(ang)}°", f"{dist.min():.1f} … {dist.max():.1f} nm",
             f"{span(th, 4)}°"]]
    return md_table(["Monte Carlo", "travel direction atan2(Δy, Δx)", "distance travelled", "heading θ at 2 ms"],
                    rows)


# ----------------------------------------------------------------------------------- SerpenBot goal control
# The trained default network comes from train_default() (cached on disk; a cold cache trains it once,
# ~7 s, and every generator below reuses it in the same process).
_GOAL_DURATION = 300.0          # s, the three goals of 6.5.3 (serpenbot_goal's default run)


def _goal_net():
    from plants.systems.serpenbot_control import train_default
    return train_default()


def _span(a, d: int, unit: str = "") -> str:
    """'lo–hi' of ``a`` with ``d`` decimals (one value if they print alike)."""
    lo, hi = f"{float(np.min(a)):.{d}f}", f"{float(np.max(a)):.{d}f}"
    return _minus(lo if lo == hi else f"{lo}–{hi}") + unit


def _experiment_label(key: str) -> str:
    from plants.systems.serpenbot_control import EXPERIMENTS
    e = EXPERIMENTS[key]
    fig = "Fig. " + key.removeprefix("fig_").replace("_", "-", 1).replace("_", "")
    gx, gy = (_minus(f"{g * 1e3:g}") for g in e["goal"][:2])
    return f"{fig} start [0, 0, {e['start'][2]:.3f}] → goal [{gx}, {gy}] mm"


@functools.lru_cache(maxsize=None)
def _goal_runs():
    """The three goals of 6.5.3 (ideal pose), printed law and stopping rule 0.1 / 0.5 mm, one batch of 9."""
    from cosim import simulate
    from plants.systems.serpenbot_control import RECORD, batch_values, goal_summary, serpenbot_goal
    from plants.systems.serpenbot_eval import goal_metrics
    tols = (0.0, 0.1e-3, 0.5e-3)
    per = [batch_values(tolerance=t) for t in tols]
    vals = {k: [x for p in per for x in p[k]] for k in per[0]}
    res = simulate(serpenbot_goal(_goal_net()[0]), _GOAL_DURATION, step=1.0 / 30.0, n=3 * len(tols),
                   values=vals, record=RECORD, progress=False)
    return tols, goal_summary(res), goal_metrics(res)


@table("serpenbot_goal_control", fast=False)
def _serpenbot_goal_control() -> str:
    """PID-N-RFL on the calibrated kinematic SerpenBot (6.2.4, 6.3.3, 6.5.3): the default network and
    its held-out scores, the plant's speeds, the three goals under the printed law and the stopping
    rule (one batched run of 300 s, ~6 s; the network: train_default, ~7 s when not cached)."""
    from cosim import simulate
    from plants.controllers.cache import train_inverse_cached
    from plants.controllers.pid_rfl import MAX_OFFSET
    from plants.systems.serpenbot import DEG
    from plants.systems.serpenbot import serpenbot_kinematic
    from plants.systems.serpenbot_control import EXPERIMENTS, training_data
    net, losses = _goal_net()
    test = training_data(n=3000, seed=99)
    act, gain = net.control(test["v"], test["omega"])
    turning = test["gain"] > 0.05                  # a 0-5 % offset is indistinguishable from forward
    fwd = test["action"] == 0
    acc_turn = float(np.mean(act[turning] == test["action"][turning])) * 100
    acc_fwd = float(np.mean(act[fwd] == 0)) * 100
    rmse = float(np.sqrt(np.mean((gain - test["gain"])[turning] ** 2)))
    saturated = (np.array([1e-2, 1e-2]), np.array([30.0, -30.0]))     # PID commands far outside the data
    g_sat = net.control(*saturated)[1]
    d = training_data()                                                # the 20,000 training actions
    raw = train_inverse_cached(d, epochs=len(losses), seed=0, decouple=False)[0]   # cached like the default
    g_raw = raw.control(*saturated)[1]
    r = simulate(serpenbot_kinematic(28, calibrated=True), 1.0, step=1.0, n=2,
                 values={"spot.value": [[0.0, -MAX_OFFSET], [0.0, MAX_OFFSET]]},
                 record=["drive.theta"], progress=False)
    w = (r.batched("drive.theta")[-1] - r.batched("drive.theta")[0]).ravel()
    radius = float(d["v"].max() / np.abs(w).max())
    tols, summ, m = _goal_runs()
    n = len(EXPERIMENTS)
    reach = summ["time_within_0.5mm_s"]
    steady = np.array(summ["steady_distance_mm_min_mean_max"][:n])
    fin = m["final_error"] / 1e-3
    stop = " / ".join(f"{t * 1e3:g}" for t in tols[1:])
    stop_err = " / ".join(_span(fin[n * i:n * (i + 1)], 3) for i in range(1, len(tols)))
    rows = [
        ["inverse network", "loss converges (Figs. 6-11, 6-19)",
         f"loss {losses[0]:.2f} → {losses[-1]:.3f} in {len(losses)} epochs; {len(test['v']):,} held-out random "
         f"actions: {acc_turn:.1f} % of the turns (offsets > 5 %) and {acc_fwd:.0f} % of the forwards classified "
         f"right, gain RMSE {rmse:.3f}; a saturated turn command gives gain {g_sat[0]:.2f} / {g_sat[1]:.2f} "
         f"(trained on the raw (v, ω) pairs, `decouple=False`: {g_raw[0]:.2f} / {g_raw[1]:.2f})"],
        ["speed", "≈ 100 µm/s",
         f"{_span(d['v'] * 1e6, 0)} µm/s (the 6-9 fit to 68 µm/s); turn rate {_minus(f'{w[0] / DEG:+.1f}')} / "
         f"{_minus(f'{w[1] / DEG:+.1f}')} °/s at the {MAX_OFFSET * 1e6:g} µm offset; smallest turn radius "
         f"v/ω_max ≈ {radius * 1e3:.2f} mm"],
        *[[_experiment_label(k), "reached",
           f"within 0.5 mm after {reach[i]:.1f} s" if reach[i] is not None else "**not** within 0.5 mm"]
          for i, k in enumerate(EXPERIMENTS)],
        ["steady-state error", "0.1–0.5 mm",
         f"**printed law** (no stopping rule): the robot loops through the goal, distance "
         f"{steady[:, 0].min():.2f}–{steady[:, 2].max():.2f} mm (mean {_span(steady[:, 1], 2)} mm over the "
         f"last 60 s); **stopping rule** `ctrl.tolerance` = {stop} mm: the shutter closes and the error is "
         f"{stop_err} mm"],
    ]
    return md_table(["", "paper", f"model ({_GOAL_DURATION:g} s, ideal pose)"], rows)


@functools.lru_cache(maxsize=None)
def _camera_runs():
    """The three goals of 6.5.3 through camera, pose estimate, servo and stage, printed law (300 s, ~30 s)."""
    from cosim import simulate
    from plants.systems.serpenbot_camera import CAMERA_RECORD, camera_start_values, serpenbot_goal_camera
    from plants.systems.serpenbot_control import EXPERIMENTS
    start = np.array([e["start"] for e in EXPERIMENTS.values()])
    goal = np.array([e["goal"][:2] for e in EXPERIMENTS.values()])
    vals = camera_start_values(start, goal)
    vals["ctrl.tolerance"] = np.zeros(len(start))
    return simulate(serpenbot_goal_camera(_goal_net()[0]), _GOAL_DURATION, step=1.0 / 30.0, n=len(start),
                    interval=1.0 / 30.0, values=vals, record=CAMERA_RECORD, progress=False)


@table("serpenbot_goal_camera", fast=False)
def _serpenbot_goal_camera() -> str:
    """The three goals of 6.5.3 through the camera (printed law) next to the ideal-pose loop of the
    serpenbot_goal_control table; the pose error the controller sees."""
    from plants.systems.serpenbot_control import EXPERIMENTS
    from plants.systems.serpenbot_eval import goal_metrics
    res = _camera_runs()
    n = len(res.time)
    err = np.hypot(res.batched("est.x").reshape(n, -1) - res.batched("drive.x").reshape(n, -1),
                   res.batched("est.y").reshape(n, -1) - res.batched("drive.y").reshape(n, -1))
    seen = res.batched("ctrl.samples").reshape(n, -1) > 0         # from the first frame the controller used
    cam = goal_metrics(res)["t_reach"]
    ideal = _goal_runs()[1]["time_within_0.5mm_s"]

    def at(t):
        return "**not** within 0.5 mm" if t is None or not np.isfinite(t) else f"within 0.5 mm after {t:.1f} s"

    rows = [["pose error \\|estimate − truth\\|, all three runs", f"≤ {err[seen].max() * 1e6:.1f} µm", "0 (true pose)"]]
    rows += [[_experiment_label(k), at(cam[i]), at(ideal[i])] for i, k in enumerate(EXPERIMENTS)]
    return md_table([f"printed law, {_GOAL_DURATION:g} s", "through the camera", "ideal pose"], rows)


_EVAL_TOLERANCES = (0.25e-3, 0.0, 0.1e-3, 0.4e-3)    # m: the evaluated rule, the printed law, two more


@functools.lru_cache(maxsize=None)
def _ideal_eval():
    """100 random pairs (seed 0), ideal pose, 400 s, under each of _EVAL_TOLERANCES: one batch of 400
    (~50 s CPU). Returns the goal_metrics of each tolerance."""
    from cosim import simulate
    from plants.systems.serpenbot_control import serpenbot_goal
    from plants.systems.serpenbot_eval import EVAL_RECORD, eval_values, goal_metrics, random_pairs
    start, goal = random_pairs(100, 0)
    k = len(_EVAL_TOLERANCES)
    vals = eval_values(np.tile(start, (k, 1)), np.tile(goal, (k, 1)), camera=False)
    vals["ctrl.tolerance"] = np.repeat(_EVAL_TOLERANCES, len(start))
    res = simulate(serpenbot_goal(_goal_net()[0]), 400.0, step=1.0 / 30.0, n=k * len(start), interval=1.0 / 30.0,
                   record=EVAL_RECORD, values=vals, progress=False)
    m = goal_metrics(res)
    n = len(start)
    return {tol: {key: (v[i * n:(i + 1) * n] if isinstance(v, np.ndarray) and v.shape[:1] == (k * n,) else v)
                  for key, v in m.items()} for i, tol in enumerate(_EVAL_TOLERANCES)}


def _p(a, scale: float, d: int) -> str:
    """median / 90th percentile / max of the finite values of ``a`` (— if none)."""
    a = np.asarray(a, float)[np.isfinite(a)] / scale
    return " / ".join(f"{np.percentile(a, q):.{d}f}" for q in (50, 90, 100)) if a.size else "—"


@table("serpenbot_goal_eval", fast=False)
def _serpenbot_goal_eval() -> str:
    """The 100-goal evaluation of the ideal-pose loop (serpenbot_eval.goal_metrics), stopping rule
    0.25 mm and printed law."""
    rows = []
    for tol, label in ((0.25e-3, "ideal pose, stopping rule 0.25 mm"), (0.0, "ideal pose, printed law")):
        m = _ideal_eval()[tol]
        succ = f"{np.mean(m['success']) * 100:.0f} %" + (f" (at t = {m['duration']:.0f} s)" if tol == 0 else "")
        rows.append([label, succ, f"{np.mean(m['reached']) * 100:.0f} %", _p(m["final_error"], 1e-3, 3 if tol else 2),
                     _p(m["t_reach"], 1.0, 1), _p(m["t_stop"], 1.0, 1), _p(m["path_ratio"], 1.0, 2)])
    printed = _ideal_eval()[0.0]
    table_md = md_table(["loop, law", "success ≤ 0.5 mm", "reached", "final error [mm]", "t_reach [s]",
                         "t_stop [s]", "path ratio"], rows)
    return (table_md + f"\n\nPrinted law, ideal pose: closest approach ≤ {printed['min_error'].max() * 1e3:.2f} mm "
            f"for all {len(printed['min_error'])} pairs, final distance up to {printed['final_error'].max() * 1e3:.2f} "
            "mm.")


@table("serpenbot_stopping_rule", fast=False)
def _serpenbot_stopping_rule() -> str:
    """The stopping rule's tolerance on the 100 pairs (ideal pose; the batch of serpenbot_goal_eval)."""
    rows = []
    for tol in sorted(t for t in _EVAL_TOLERANCES if t > 0):
        m = _ideal_eval()[tol]
        rows.append([f"{tol * 1e3:g} mm", f"{np.mean(m['stopped']) * 100:.0f} %",
                     f"{m['final_error'].max() * 1e3:.3f} mm", f"{np.mean(m['success']) * 100:.0f} %"])
    return md_table(["ctrl.tolerance (ideal pose, 100 pairs, 400 s)", "stopped", "final error ≤",
                     "success ≤ 0.5 mm"], rows)


# ----------------------------------------------------------------------------------- AFAM
# The AFAM model is SI (decision D20); these tables show µm / nm.
_UM, _NM = 1e6, 1e9


def _afam_box(ext, k=_UM, d=1, unit="µm"):
    return " × ".join(f"{v * k:.{d}f}" for v in ext) + f" {unit}"


def _afam_levels_product(levels):
    """'3⁴·21·7⁴' from the level counts (in order of first appearance)."""
    sup = str.maketrans("0123456789", "⁰¹²³⁴⁵⁶⁷⁸⁹")
    counts = {}
    for n in levels:
        counts[n] = counts.get(n, 0) + 1
    return "·".join(str(n) if c == 1 else f"{n}{str(c).translate(sup)}" for n, c in counts.items())


@table("afam_table_i")
def _afam_table_i() -> str:
    """Table I from its one source, plants.afam.TABLE_I: as printed (µm) and in SI (m)."""
    from plants.afam import TABLE_I
    import numpy as np

    def si(v):
        return "0" if v == 0 else np.format_float_scientific(v, unique=True, trim="-", exp_digits=1)

    rows = [[f"`{k}`", r.nominal.description, r.nominal.printed.replace(" um", " µm"),
             f"{si(r.value)} {r.unit}", f"± {si(r.bound.value)} {r.bound.unit}", str(r.levels), r.method]
            for k, r in TABLE_I.items()]
    return md_table(["parameter", "meaning", "Table I (printed)", "SI", "error bound", "levels", "method"], rows)


@table("afam_published")
def _afam_published() -> str:
    """Figs. 3-5 ... 3-7 and the Monte Carlo count against the printed model (b0 = a0/2)."""
    import numpy as np
    from plants.afam import AFAMParams
    from plants.afam import analysis as an
    p = AFAMParams()
    levels = [an.grid_levels(p)[k].size for k in an.GRID_ORDER]
    runs = int(np.prod(levels))
    same = "identical: 21 = 3·7" if runs == 3 ** 5 * 7 ** 5 else f"the text's 3⁵·7⁵ = {3 ** 5 * 7 ** 5:,}"
    ws, _ = an.workspace(p)
    rep, _ = an.repeatability(p)
    g = an.uncertainty_grid(p, reuse="translation")      # = reuse="none" to 1e-17 m (tests)
    rows = [["Monte Carlo count", "\"3⁵·7⁵\"", f"{_afam_levels_product(levels)} = {runs:,} ({same})",
             "`microcosim afam grid`"],
            ["workspace (Fig. 3-6)", "≈ 50 × 50 × 800 µm", f"{_afam_box(an.extent(ws))} ({len(ws):,} runs)",
             "`microcosim afam workspace`"],
            ["repeatability (Fig. 3-7)", "≈ 40 × 5 × 20 nm", _afam_box(an.extent(rep), _NM, 1, "nm"),
             "`microcosim afam repeatability`"],
            ["uncertainty box, Table I grid (Fig. 3-5)", "≈ 20 × 40 × 30 µm",
             f"{_afam_box(an.extent(g.tips))} ({g.runs:,} runs)", "`microcosim afam grid`"]]
    return md_table(["published", "paper", f"printed model (b0 = {p.b0 * _UM:g} µm)", "regenerate"], rows)


@table("afam_model_numbers")
def _afam_model_numbers() -> str:
    """More numbers of the printed model: the tip at X = 0, the arm angles, λ4, the workspace
    height and linearity, the b0 window of decision D11."""
    import numpy as np
    from plants.afam import AFAMParams, fk
    from plants.afam import analysis as an
    p = AFAMParams()
    X0 = np.zeros(4)
    r = fk(X0, p)
    up = fk(X0, p.replace(tip_side=1)).tip[0]
    pitch, yaw = an.arm_angles(r.w[0], p.h0)
    ws, _ = an.workspace(p)
    rep, _ = an.repeatability(p)
    ratio = an.extent(ws) / an.extent(rep)
    lam4 = float(np.abs(fk(an._input_grid(0.0, 50e-6, 10), p).lam[:, 3]).max())
    b = an.b0_bounds(p)
    corner, _ = an.worst_b0_corner(p)
    names = {"xc1": "x_c1", "yc1": "y_c1", "xc2": "x_c2", "yc2": "y_c2"}
    corner_txt = ", ".join(f"{names.get(k, k)} {'+' if v > 0 else '−'} {abs(v) * _UM:g}" for k, v in corner.items())
    t = r.tip[0] * _UM
    rows = [["tip at X = 0 (offset down, `tip_side=-1`)", f"({t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f}) µm"],
            ["tip at X = 0, other branch (`tip_side=+1`)", f"z = {up[2] * _UM:.1f} µm above the substrate"],
            ["arm pitch ψ, yaw at X = 0", f"{np.degrees(pitch):.1f}°, {np.degrees(yaw):.1f}°"],
            ["max \\|λ4\\| over the workspace (10⁴ solutions)",
             "below 1e-12 1/m (λ4 = 0, decision D12)" if lam4 < 1e-12 else f"{lam4:.1e} 1/m"],
            ["workspace height z", f"{ws[:, 2].min() * _UM:.1f} … {ws[:, 2].max() * _UM:.1f} µm (no substrate "
             "in the model)"],
            ["workspace box / repeatability box (inputs 0–50 µm / 0–10 nm)",
             " / ".join(f"{v:.0f}" for v in ratio) + " (x / y / z; 5000 if linear)"],
            ["b0 ≥ (cable reaches the arm) at X = 0", f"{b['b0_min_at_X0'] * _UM:.2f} µm"],
            ["b0 ≥ over the 0–50 µm workspace", f"{b['b0_min_workspace'] * _UM:.2f} µm"],
            ["b0 ≥ over the whole Table I grid", f"{b['b0_min_table_I_grid'] * _UM:.2f} µm (worst corner: "
             f"{corner_txt} µm)"],
            ["b0 < (nominal tip above the substrate, z > 0 at X = 0)",
             f"{b['b0_max_tip_above_substrate'] * _UM:.1f} µm"],
            ["b0 < a0 (3-19)", f"{b['b0_max_a0'] * _UM:g} µm"]]
    return md_table(["quantity", f"printed model (b0 = {p.b0 * _UM:g} µm)"], rows)


@table("afam_one_at_a_time")
def _afam_one_at_a_time() -> str:
    """Tip box when one Table I parameter alone sweeps its levels (X = 0)."""
    from plants.afam import TABLE_I, AFAMParams
    from plants.afam import analysis as an
    boxes = an.one_at_a_time(AFAMParams())
    rows = [[f"`{k}` ± {TABLE_I[k].bound.value * _UM:g} µm ({TABLE_I[k].levels} levels)", _afam_box(v)]
            for k, v in boxes.items()]
    return md_table(["parameter swept alone", "tip box x × y × z"], rows)


@table("afam_other_b0", fast=False)
def _afam_other_b0() -> str:
    """Workspace and Table I grid boxes for other b0 (decision D11: b0 is never printed)."""
    from plants.afam import AFAMParams
    from plants.afam import analysis as an
    rows = []
    for b0 in (700e-6, 805e-6, 1000e-6, 1400e-6):
        p = AFAMParams(b0=b0)
        ws, _ = an.workspace(p)
        g = an.uncertainty_grid(p, reuse="translation")
        rows.append([f"{b0 * _UM:g} µm" + (" (default, a0/2)" if b0 == AFAMParams().b0 else ""),
                     _afam_box(an.extent(ws), d=0), _afam_box(an.extent(g.tips), d=0)])
    return md_table(["b0", "workspace box", "Table I grid box"], rows)


# ----------------------------------------------------------------------------------- page
def _pattern(name: str) -> re.Pattern:
    return re.compile(rf"(<!-- generated: {re.escape(name)} -->\n)(.*?)(<!-- end: {re.escape(name)} -->)", re.S)


def render(names=None) -> dict[str, str]:
    """Compute the tables ``names`` (default all); returns name -> markdown."""
    out = {}
    for name in names or TABLES:
        if name not in TABLES:
            raise KeyError(f"no generated table {name!r}; known: {', '.join(TABLES)}")
        log.info("computing %s", name)
        out[name] = TABLES[name].fn().strip()
    return out


def apply(page: str, tables: dict[str, str]) -> str:
    """The page with each generated region replaced; a region missing from the page is an error."""
    for name, md in tables.items():
        pat = _pattern(name)
        if not pat.search(page):
            raise KeyError(f"{PAGE.name} has no region <!-- generated: {name} --> ... <!-- end: {name} -->")
        page = pat.sub(lambda m: m.group(1) + md + "\n" + m.group(3), page)
    return page


def stale(page: str, tables: dict[str, str]) -> list[str]:
    """Names of the tables whose region in ``page`` differs from the computed markdown."""
    return [name for name, md in tables.items() if _pattern(name).search(page).group(2).strip() != md]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if the page is stale; write nothing")
    ap.add_argument("--only", nargs="+", metavar="NAME", help=f"tables to compute ({', '.join(TABLES)})")
    ap.add_argument("--fast", action="store_true", help="only the fast tables")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    names = args.only or [n for n, t in TABLES.items() if t.fast or not args.fast]
    try:
        tables = render(names)
        page = PAGE.read_text(encoding="utf-8")
        new = apply(page, tables)
    except KeyError as e:
        print(f"reproduce: {e.args[0]}", file=sys.stderr)
        return 2
    if args.check:
        bad = stale(page, tables)
        if bad:
            print(f"reproduce: stale tables in {PAGE.name}: {', '.join(bad)} (run python docs/reproduce.py)",
                  file=sys.stderr)
            return 1
        print(f"{len(tables)} tables up to date")
        return 0
    PAGE.write_text(new, encoding="utf-8")
    print(f"wrote {len(tables)} tables to {PAGE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
