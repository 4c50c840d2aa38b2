"""Fig. 3-10 trends of the SolarPede model (speed vs voltage, frequency, friction; conveyor), 0.2 s
runs, trot gait unless stated. Run: ``python examples/repro_solarpede.py`` (about 10 s). Fig. 3-10 is
missing from the seed, so only the trends can be compared; numbers are quoted in
docs/reproduction.md."""

import numpy as np

from plants.presets import TABLE_II
from plants.solarpede import GAITS, chevron_stiffness, stroke_gain
from plants.systems.solarpede import travel_speed

T = 0.2


def show(label, xs, v, unit=""):
    print(f"  {label}: " + ", ".join(f"{x:g}{unit}: {s * 1e6:.1f}" for x, s in zip(xs, v)) + " um/s")


if __name__ == "__main__":
    k_c = chevron_stiffness(6, 1e-10, TABLE_II["E_Si"].value, np.deg2rad(3.4), TABLE_II["l_b"].value)
    print(f"k_c (3-28, A = one beam) = {k_c:.1f} N/m; "
          f"f_BW = {556.8 / (2 * np.pi):.1f} Hz; |lag| at 400 Hz = {stroke_gain(400.0, 556.8 / (2 * np.pi)):.3f}")
    V = [0.5, 1.0, 2.0, 3.0, 5.0, 8.0]
    _, v = travel_speed(T, n=len(V), values={"volts.value": V})
    show("a) voltage (50 Hz)", V, v, " V")
    print(f"     v(8 V)/v(5 V) = {v[-1] / v[-2]:.3f} (V^2 ratio 2.56)")
    f = [5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 400.0]
    _, v = travel_speed(T, n=len(f), values={"freq.value": f})
    show("b) frequency (5 V)", f, v, " Hz")
    print("     step per cycle [nm]: " + ", ".join(f"{s / x * 1e9:.2f}" for x, s in zip(f, v)))
    mu = np.array([0.1, 0.2, 0.4, 0.8, 1.6])
    _, v = travel_speed(T, n=len(mu), values={"robot.mu_s": mu, "robot.mu_d": 0.825 * mu})
    show("c) friction mu_s (mu_d = 0.825 mu_s; 5 V, 50 Hz)", mu, v)
    _, vp = travel_speed(T, n=3, mode="conveyor", signal="robot.p", values={"robot.M_p": [1e-9, 1e-8, 1e-7]})
    show("conveyor payload speed vs payload mass", [1, 10, 100], vp, " ug")
    for g in sorted(GAITS):
        res, v = travel_speed(T, gait=g)
        print(f"  gait {g:5s}: v {v[0] * 1e6:7.2f} um/s, heading after {T} s {res.single('robot.phi')[-1]:+.2e} rad")
