"""Monte Carlo over surface friction (section 4.4.3, Fig. 4-9): one batched run of the 2D ChevBot.

"We randomized the friction constant to emulate varying surface conditions of the substrate, with
friction constants between 0.1 and 0.3": each instance draws its own static coefficient for each of
the three contacts (foot 11, foot 12, dimple) uniformly in [0.1, 0.3] — uneven between contacts —
with μ_d = 0.9 μ_s (the ratio of Fig. 4-6).
"""

from __future__ import annotations

import numpy as np




def friction_samples(n: int, seed: int = 0, low: float = 0.1, high: float = 0.3, ratio: float = 0.9) -> dict:
    """Per-instance friction values for ``chevbot_2d`` (``body.mu_s``, ``body.mu_d``: (n, 3))."""
    rng = np.random.default_rng(seed)
    mu = rng.uniform(low, high, size=(n, 3))
    return {"body.mu_s": mu, "body.mu_d": ratio * mu}


def plot_trajectories(result, path, title="ChevBot 2D, friction Monte Carlo (cf. Fig. 4-9)"):
    """x-y trajectories of every instance (µm), starting at the origin."""
    from matplotlib.figure import Figure
    x = (result.batched("body.x") - result.batched("body.x")[0]) * 1e6
    y = (result.batched("body.y") - result.batched("body.y")[0]) * 1e6
    fig = Figure(figsize=(6, 5))
    ax = fig.add_subplot()
    for i in range(result.n):
        ax.plot(x[:, i], y[:, i], lw=1)
        ax.plot(x[-1, i], y[-1, i], "k.", ms=3)
    ax.plot(0, 0, "ro", ms=4, label="start")
    ax.set_xlabel("x [µm]")
    ax.set_ylabel("y [µm]")
    ax.set_title(f"{title}\n{result.n} instances, {result.time[-1] * 1e3:.3g} ms")
    ax.axis("equal")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path
