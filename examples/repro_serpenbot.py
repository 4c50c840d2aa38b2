"""Reproduction of the published SerpenBot numbers (Table VI, Fig. 5-3, Table VIII, 5.4 speeds)
with the models as printed and the calibrated variants. Run: ``python examples/repro_serpenbot.py``
(about 30 s). The numbers are quoted in docs/reproduction.md."""

import numpy as np

from plants.eta import (PRESET_LEFT, PRESET_RIGHT, beam_inertia, eta_poles, resonance_frequency,
                        serpentine_kx, serpentine_ky)
from plants.presets import TABLE_VI
from plants.serpenbot import TABLE_VIII, equal_speed_frequency
from plants.systems.serpenbot import (DEG, DYNAMIC_CALIBRATED, LEFT_LEG, LEG_ADHESION, RIGHT_LEG,
                               calibrate_dynamic, calibrate_kinematic, dynamic_rates, leg_powers,
                               run_kinematic)


def table_vi():
    print("== Table VI (eqs. 5-4, 5-5, 5-7, Table V as printed) ==")
    for side, P in (("left", PRESET_LEFT), ("right", PRESET_RIGHT)):
        pub = TABLE_VI[side].value / 1e3
        I = beam_inertia(P["t_b"], P["h"])
        ky = float(serpentine_ky(P["E"], I, I, P["l_o"], P["l_p"], P["N"]))
        kx = float(serpentine_kx(P["E"], I, I, P["l_o"], P["l_p"], P["N"]))
        f = float(resonance_frequency(ky, P["m"], P["N_s"]))
        print(f"  {side:5s} k_y {ky:.4f} N/m  k_x {kx:.2f} N/m  f {f / 1e3:.2f} kHz  (paper {pub} kHz, "
              f"ratio {f / 1e3 / pub:.2f})")
    print("== Fig. 5-3 poles (zeta 0.05; thermal pole of the SerpenBot heat block, tau 2.49 ms) ==")
    for side, P in (("left", PRESET_LEFT), ("right", PRESET_RIGHT)):
        I = beam_inertia(P["t_b"], P["h"])
        ky = serpentine_ky(P["E"], I, I, P["l_o"], P["l_p"], P["N"])
        p = eta_poles(ky, P["m"], P["N_s"], 0.05, tau_th=2.49e-3)
        print(f"  {side:5s} " + ", ".join(f"{complex(z):.4g}" for z in np.ravel(p)))


def kinematic():
    print("== Kinematic variant (6-8, 6-9), default laser 0.1 W, 692.8 um spot on the body centre ==")
    print(f"  power on each ETA region: {leg_powers()[1] * 1e3:.3f} mW")
    for label, kw in (("printed defaults K_l 1e-4, zeta 0.05", {}), ("calibrated", {"calibrated": True})):
        print(f"  -- {label}")
        for design in (28, 29):
            d = TABLE_VIII[design]
            main = d.get("forward", d.get("backward"))
            rates = [main, d["left"], d["right"], equal_speed_frequency(*d["f_n"], zeta=0.05)]
            _, v, w = run_kinematic(5.0, step=0.05, n=4, values={"rate.value": rates}, design=design, **kw)
            for f, vv, ww in zip(rates, v, w):
                print(f"     design {design} f {f:7.1f} Hz: v {vv * 1e6:10.4f} um/s  omega {ww / DEG:8.4f} deg/s")
    c = calibrate_kinematic()
    print("  -- calibration (least_squares, design 28):")
    print(f"     K_l = ({c['K_l'][0]:.4e}, {c['K_l'][1]:.4e}) m/(s W), zeta = {c['zeta']:.4f}, cost {c['cost']:.4g}")
    for k, r in c["residuals"].items():
        unit, s = ("um/s", 1e6) if k.startswith("v") else ("deg/s", 1 / DEG)
        print(f"     {k:14s} model {c['model'][k] * s:9.3f}  residual {r * s:+.3f} {unit}")
    h = c["held_out"]
    print(f"     held out: design 29 backward v {h['v_backward'] * 1e6:.2f} um/s vs -57 "
          f"(error {h['error'] * 1e6:+.2f} um/s, {h['rel_error'] * 100:+.1f} % of 57)")
    print(f"     held out: design 28 at 1000 Hz (Table VIII: straight) omega {h['omega_forward'] / DEG:+.3f} deg/s")
    turns = ", ".join(f"{k} {v / DEG:.2f} deg/s" for k, v in c["design29"].items())
    print("     design 29 turns (not fitted): " + turns)


def dynamic():
    print("== Dynamic model (6-1 ... 6-6), 1 kHz pulsed, 30 ms, speed over 15-30 ms ==")
    rear = (LEFT_LEG[0], 0.0)
    cases = [("printed (gravity only), 0.1 W, centre", dict(P=0.1, off=(0, 0), adh=(0, 0, 0))),
             ("printed (gravity only), 0.2 W, centre", dict(P=0.2, off=(0, 0), adh=(0, 0, 0))),
             ("leg adhesion 1e-8 N, 0.07 W, centre", dict(P=0.07, off=(0, 0), adh=LEG_ADHESION)),
             ("leg adhesion 1e-8 N, 0.1 W, centre", dict(P=0.1, off=(0, 0), adh=LEG_ADHESION)),
             ("leg adhesion 1e-8 N, 0.2 W, centre", dict(P=0.2, off=(0, 0), adh=LEG_ADHESION)),
             ("leg adhesion 1e-8 N, 0.2 W, rear centre", dict(P=0.2, off=rear, adh=LEG_ADHESION)),
             ("leg adhesion 1e-8 N, 0.2 W, left leg", dict(P=0.2, off=LEFT_LEG, adh=LEG_ADHESION)),
             ("leg adhesion 1e-8 N, 0.2 W, right leg", dict(P=0.2, off=RIGHT_LEG, adh=LEG_ADHESION))]
    vals = {"power.value": [c["P"] for _, c in cases], "spot.value": [c["off"] for _, c in cases],
            "body.adhesion": [c["adh"] for _, c in cases]}
    _, v, w = dynamic_rates(n=len(cases), values=vals)
    for (label, _), vv, ww in zip(cases, v, w):
        print(f"  {label:42s} v {vv * 1e6:8.3f} um/s  omega {ww / DEG:7.3f} deg/s")
    rates = [600.0, 1000.0, 1700.0, 1100.0, 2000.0, 700.0]
    _, v, w = dynamic_rates(n=len(rates), values={"laser.rate": rates}, P_avg=0.2, offset=rear,
                            adhesion=LEG_ADHESION)
    print("  Table VIII frequencies (0.2 W, rear centre, leg adhesion 1e-8 N):")
    for f, vv, ww in zip(rates, v, w):
        print(f"     f {f:6.0f} Hz: v {vv * 1e6:8.3f} um/s  omega {ww / DEG:7.3f} deg/s")
    c = calibrate_dynamic()
    print(f"  -- calibration: heat_gain {c['heat_gain']:.4f} (preset {DYNAMIC_CALIBRATED['heat_gain']}); grid "
          + ", ".join(f"{g:g}: {s * 1e6:.2f}" for g, s in zip(c["grid"], c["grid_speed"])) + " um/s")
    print(f"     verification v {c['v_forward'] * 1e6:.3f} um/s (residual {c['residual'] * 1e6:+.3f} um/s)")
    print(f"     held out: spot on left leg omega {c['omega_left_leg_spot'] / DEG:.2f} deg/s, on right leg "
          f"{c['omega_right_leg_spot'] / DEG:.2f} deg/s (published turns 2.3-3.8 deg/s)")


if __name__ == "__main__":
    table_vi()
    kinematic()
    dynamic()
