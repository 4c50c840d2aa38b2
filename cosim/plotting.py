"""Plots of results: a :class:`matplotlib.figure.Figure` built directly (no pyplot, the user's
backend is never touched), saved to PNG when a path is given."""

from __future__ import annotations

from pathlib import Path


def plot_result(result, names=None, path=None, title=None, instances=None, max_instances=20):
    """One axis per signal against time; batches draw up to ``max_instances`` instances."""
    from matplotlib.figure import Figure
    names = list(names or result.names)
    fig = Figure(figsize=(8, 1.8 + 1.6 * len(names)))
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)
    idx = list(range(min(result.n, max_instances))) if instances is None else list(instances)
    for ax, name in zip(axes[:, 0], names):
        a = result.batched(name)
        flat = a.reshape(a.shape[0], a.shape[1], -1)
        for i in idx:
            for j in range(flat.shape[2]):
                label = f"#{i}" if result.n > 1 else (f"[{j}]" if flat.shape[2] > 1 else None)
                ax.plot(result.time, flat[:, i, j], lw=1, label=label)
        ax.set_ylabel(f"{name}\n[{result.units.get(name, '1')}]", fontsize=8)
        ax.grid(True, alpha=0.3)
        if flat.shape[2] > 1 and result.n == 1:
            ax.legend(fontsize=7, loc="best")
    axes[-1, 0].set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110)
        return path
    return fig
