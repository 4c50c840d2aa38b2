"""Trained inverse-kinematics networks saved and loaded instead of retrained on every run.

A network is stored as its state dict (the torch ``Sequential`` parameter names ``0.weight``,
``0.bias``, ``2.weight``, ... as numpy arrays, so loading needs no torch), its input range
(``lo``, ``hi``), the per-epoch losses and the training settings (JSON), in one ``.npz`` file named
by a SHA-256 key of the training data, the settings, the starting network (transfer learning) and
:data:`FORMAT` (bumped whenever the training code changes what a key produces).

Cache directory: ``$MICROCOSIM_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/microcosim``, else
``~/.cache/microcosim``; the networks go to its ``inverse_nets`` subfolder. A cache that cannot be
written (read-only home) only costs the retraining: a warning is logged and the network returned.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from pathlib import Path

import numpy as np

from .pid_rfl import InverseNet, train_inverse

__all__ = [
    "FORMAT",
    "cache_dir",
    "cached_arrays",
    "load_network",
    "network_key",
    "save_network",
    "train_inverse_cached",
]

log = logging.getLogger("microcosim.controllers")

#: version of the stored format and of the training code behind a key
FORMAT = 1
ENV = "MICROCOSIM_CACHE_DIR"
_LAYERS = ("0", "2", "4")        # indices of the Linear layers in train_inverse's Sequential


def cache_dir(root=None) -> Path:
    """The folder holding the cached networks (not created here)."""
    if root is not None:
        return Path(root)
    if os.environ.get(ENV):
        return Path(os.environ[ENV]) / "inverse_nets"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "microcosim" / "inverse_nets"


def _net_digest(net: InverseNet | None) -> str:
    if net is None:
        return "none"
    h = hashlib.sha256()
    for W, b in net.weights:
        h.update(np.ascontiguousarray(W, float).tobytes())
        h.update(np.ascontiguousarray(b, float).tobytes())
    h.update(np.asarray(net.lo, float).tobytes() + np.asarray(net.hi, float).tobytes())
    return h.hexdigest()


def network_key(data: dict, settings: dict, init: InverseNet | None = None) -> str:
    """SHA-256 over the training arrays (``v``, ``omega``, ``action``, ``gain``), the settings
    (sorted JSON), the starting network and :data:`FORMAT` (first 24 hex digits)."""
    h = hashlib.sha256()
    for k in ("v", "omega", "action", "gain"):
        a = np.ascontiguousarray(np.asarray(data[k], float).ravel())
        h.update(k.encode() + str(a.size).encode() + a.tobytes())
    h.update(json.dumps(settings, sort_keys=True).encode())
    h.update(_net_digest(init).encode())
    h.update(f"format={FORMAT}".encode())
    return h.hexdigest()[:24]


def save_network(path, net: InverseNet, settings: dict, losses=()) -> Path:
    """Write ``net`` (state dict, range), its settings and losses to ``path`` (atomically)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {}
    for name, (W, b) in zip(_LAYERS, net.weights):
        arrays[f"{name}.weight"], arrays[f"{name}.bias"] = np.asarray(W, float), np.asarray(b, float)
    arrays.update(lo=np.asarray(net.lo, float), hi=np.asarray(net.hi, float),
                  losses=np.asarray(losses, float),
                  settings=np.array(json.dumps(settings, sort_keys=True)), format=np.array(FORMAT))
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def load_network(path):
    """Read a file of :func:`save_network`: (:class:`InverseNet`, settings dict, losses)."""
    with np.load(Path(path), allow_pickle=False) as z:
        if int(z["format"]) != FORMAT:
            raise ValueError(f"{path}: network format {int(z['format'])}, expected {FORMAT}")
        weights = tuple((z[f"{n}.weight"].copy(), z[f"{n}.bias"].copy()) for n in _LAYERS)
        net = InverseNet(weights, tuple(float(a) for a in z["lo"]), tuple(float(a) for a in z["hi"]))
        return net, json.loads(str(z["settings"])), z["losses"].copy()


def train_inverse_cached(data: dict, *, cache=None, use_cache: bool = True, init: InverseNet | None = None,
                         **settings):
    """:func:`~plants.controllers.train_inverse` on ``data`` (dict of ``v``, ``omega``, ``action``,
    ``gain``) with ``settings`` (its keyword arguments), loaded from the cache when the same data,
    settings and starting network were trained before. ``cache``: a folder overriding
    :func:`cache_dir`. Returns (net, losses, info) with info ``{"key", "path", "loaded"}``."""
    settings = {k: v for k, v in settings.items() if k != "threads"}
    key = network_key(data, settings, init)
    path = cache_dir(cache) / f"inverse_{key}.npz"
    if use_cache and path.exists():
        try:
            net, stored, losses = load_network(path)
            if stored == json.loads(json.dumps(settings, sort_keys=True)):
                log.info("inverse network loaded from %s", path)
                return net, losses, {"key": key, "path": str(path), "loaded": True}
            log.warning("cached network %s has other settings; retraining", path)
        except (OSError, ValueError, KeyError) as exc:
            log.warning("cached network %s unreadable (%s); retraining", path, exc)
    net, losses = train_inverse(data["v"], data["omega"], data["action"], data["gain"], init=init, **settings)
    if use_cache:
        try:
            save_network(path, net, settings, losses)
            log.info("inverse network saved to %s", path)
        except OSError as exc:
            log.warning("could not write the network cache %s: %s", path, exc)
    return net, losses, {"key": key, "path": str(path), "loaded": False}


def cached_arrays(name: str, spec: dict, make, cache=None, use_cache: bool = True) -> dict:
    """Arrays ``make()`` (a dict of numpy arrays) stored as ``<name>_<key>.npz`` next to the
    networks, the key a hash of ``spec`` (JSON) and :data:`FORMAT`: for expensive training data
    (the dynamic model's random-action runs). Returns the dict."""
    key = hashlib.sha256((json.dumps(spec, sort_keys=True) + f"format={FORMAT}").encode()).hexdigest()[:24]
    path = cache_dir(cache) / f"{name}_{key}.npz"
    if use_cache and path.exists():
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k].copy() for k in z.files}
        except (OSError, ValueError) as exc:
            log.warning("cached arrays %s unreadable (%s); recomputing", path, exc)
    data = {k: np.asarray(v) for k, v in make().items()}
    if use_cache:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **data)
            os.replace(tmp, path)
        except OSError as exc:
            log.warning("could not write the cache %s: %s", path, exc)
    return data
