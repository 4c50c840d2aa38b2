"""Transfer learning of the SerpenBot's inverse kinematics (Fig. 6-10, 6.3.3): trained first on the
kinematic model, then continued on "experimental" data.

No measured image sequences exist here, so the **dynamic SerpenBot model** stands in for the
experiment: laser pulses -> per-leg opto-thermal (6-1) -> ETA (5-1 … 5-7) -> two-leg stick-slip
body (6-3 … 6-6), calibrated to 68 um/s (:func:`plants.systems.serpenbot.serpenbot`,
``calibrated=True``). Its (v, omega) for a given spot offset differ from the kinematic model's
(6-8, 6-9): another turn-rate curve, vibration in the measured speed, a different forward drift.

:func:`dynamic_training_data` applies random actions (as :func:`~.serpenbot_control.training_data`:
right / forward / left, gain uniform [0, 1], 80 px at most) to instances of the dynamic model in
batched runs and measures (v, omega) from the poses between ``settle`` and ``t_end`` (6-28:
differences of measured poses). The runs are expensive (about 0.5 s of CPU per instance), so the
data are cached on disk (:func:`plants.controllers.cache.cached_arrays`).

:func:`transfer_curve`: for each training-set size ``N`` drawn from the dynamic pool, a network
trained from scratch and one continued from the kinematic network (``train_inverse(...,
init=kinematic)``) get the same number of optimizer steps; both are scored on held-out dynamic data
(:func:`inverse_accuracy`: action classification of the turning samples and the gain RMSE).
"""

from __future__ import annotations

import numpy as np

from cosim import simulate
from plants.controllers import ACTIONS, train_inverse
from plants.controllers.cache import cached_arrays
from plants.controllers.pid_rfl import MAX_OFFSET

from .serpenbot import serpenbot

__all__ = ["dynamic_training_data", "inverse_accuracy", "samples_needed", "transfer_curve"]


def _dynamic_batch(n, seed, t_end, settle, step, max_offset):
    rng = np.random.default_rng(seed)
    A = rng.choice(np.asarray(ACTIONS), size=n)
    s = np.where(A == 0, 0.0, rng.uniform(0.0, 1.0, size=n))
    off = np.stack([np.zeros(n), -A * s * max_offset], axis=1)
    phi0 = rng.uniform(-np.pi, np.pi, size=n)
    res = simulate(serpenbot(calibrated=True), t_end, step=step, n=n, interval=step,
                   values={"spot.value": off, "body.phi": phi0}, record=["body.x", "body.y", "body.phi"])
    t = res.time
    i0 = int(np.searchsorted(t, t[0] + settle - 0.5 * step))
    x, y, ph = (res.batched(f"body.{k}").reshape(len(t), -1) for k in ("x", "y", "phi"))
    dt = t[-1] - t[i0]
    v = np.hypot(x[-1] - x[i0], y[-1] - y[i0]) / dt
    w = (ph[-1] - ph[i0]) / dt
    return {"v": v, "omega": w, "action": A, "gain": s}


def dynamic_training_data(n: int = 300, seed: int = 0, t_end: float = 0.015, settle: float = 0.0075,
                          step: float = 1e-5, batch: int = 50, max_offset: float = MAX_OFFSET,
                          cache=None, use_cache: bool = True) -> dict:
    """Random actions on the calibrated dynamic SerpenBot (the stand-in for experimental data), in
    batches of ``batch`` instances; speed and turn rate over ``[settle, t_end]``. Cached on disk.
    Returns a dict of arrays ``v`` [m/s], ``omega`` [rad/s], ``action``, ``gain``."""
    parts = []
    for i in range(0, n, batch):          # each batch cached on its own (a long run keeps its progress)
        m, sd = min(batch, n - i), seed * 100003 + i
        spec = {"what": "serpenbot_dynamic_random_actions", "n": int(m), "seed": int(sd), "t_end": t_end,
                "settle": settle, "step": step, "max_offset": max_offset}
        parts.append(cached_arrays("dynamic_data", spec,
                                   lambda m=m, sd=sd: _dynamic_batch(m, sd, t_end, settle, step, max_offset),
                                   cache, use_cache))
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def inverse_accuracy(net, data, min_gain: float = 0.05) -> dict:
    """Scores of ``net`` on ``data``: fraction of turning samples (gain > ``min_gain``; smaller
    offsets are indistinguishable from forward) classified correctly, and the gain RMSE on them."""
    act, gain = net.control(data["v"], data["omega"])
    turning = np.asarray(data["gain"]) > min_gain
    return {"class_accuracy": float(np.mean(act[turning] == np.asarray(data["action"])[turning])),
            "gain_rmse": float(np.sqrt(np.mean((gain - np.asarray(data["gain"]))[turning] ** 2)))}


def _subset(data, idx):
    return {k: np.asarray(v)[idx] for k, v in data.items()}


def transfer_curve(kinematic_net, pool: dict, test: dict, counts=(10, 20, 40, 80, 160, 300),
                   steps: int = 3000, seeds=(0, 1, 2), batch: int = 64, lr: float = 1.7e-4, hidden: int = 128) -> list:
    """For each ``N`` in ``counts`` and each seed: ``N`` samples drawn from ``pool``; scratch and
    pre-trained (``init=kinematic_net``) networks trained with the same number of optimizer steps
    (``steps``, minibatches of ``batch``); scores on ``test``. Also the kinematic network itself
    (``N = 0``, pre-trained only). Returns a list of rows (dicts)."""
    rows = [{"N": 0, "seed": None, "method": "kinematic only", **inverse_accuracy(kinematic_net, test)}]
    m = len(pool["v"])
    for N in counts:
        for seed in seeds:
            idx = np.random.default_rng(1000 + seed).choice(m, size=min(N, m), replace=False)
            sub = _subset(pool, idx)
            epochs = max(1, int(np.ceil(steps / np.ceil(len(idx) / batch))))
            for method, init in (("scratch", None), ("pre-trained", kinematic_net)):
                net, _ = train_inverse(sub["v"], sub["omega"], sub["action"], sub["gain"], epochs=epochs,
                                       batch=batch, seed=seed, lr=lr, hidden=hidden, init=init)
                rows.append({"N": int(N), "seed": int(seed), "method": method, **inverse_accuracy(net, test)})
    return rows


def samples_needed(rows, class_accuracy: float = 0.95, gain_rmse: float = 0.1) -> dict:
    """Smallest ``N`` whose seed-median scores meet both targets, per method (None: no N did)."""
    out = {}
    for method in ("scratch", "pre-trained"):
        ok = None
        for N in sorted({r["N"] for r in rows if r["method"] == method}):
            sel = [r for r in rows if r["method"] == method and r["N"] == N]
            if (np.median([r["class_accuracy"] for r in sel]) >= class_accuracy
                    and np.median([r["gain_rmse"] for r in sel]) <= gain_rmse):
                ok = N
                break
        out[method] = ok
    return out
