"""Plots of a diagnosis: residuals over time, residual against its regressor, before/after."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .compare import residuals
from .data import UNSMOOTHED


def write_report(d, out_dir) -> list[Path]:
    """Write ``residuals.png``, ``regressors.png``, ``before_after.png`` into ``out_dir``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ld = d.data
    t = ld.sig.t
    before = residuals(ld, d.model_before)
    after = residuals(ld, d.model_after)
    paths = []
    chans = list(before)
    fig, axes = plt.subplots(len(chans), 1, figsize=(9, 2.6 * len(chans)), sharex=True)
    for ax, ch in zip(np.atleast_1d(axes), chans):
        ax.plot(t, before[ch], lw=0.8)
        ax.axvline(t[d.split_index], color="k", ls="--", lw=0.8)
        ax.set_ylabel(f"{ch} residual")
    np.atleast_1d(axes)[-1].set_xlabel("t [s] (dashed: start of the held-out 30 %)")
    fig.tight_layout()
    paths.append(out / "residuals.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    fig, axes = plt.subplots(len(chans), 1, figsize=(9, 2.6 * len(chans)), sharex=True)
    for ax, ch in zip(np.atleast_1d(axes), chans):
        ax.plot(t, np.linalg.norm(before[ch], axis=1), lw=0.8, label="nominal")
        ax.plot(t, np.linalg.norm(after[ch], axis=1), lw=0.8, label=d.model_after.name)
        ax.set_ylabel(f"|{ch}| error")
        ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(out / "before_after.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    sig = [f for f in d.findings if f.significant]
    if sig:
        fig, axes = plt.subplots(1, len(sig), figsize=(4 * len(sig), 3.2), squeeze=False)
        for ax, f in zip(axes[0], sig):
            fe = next(x for x in d.fitted if x.name == f.name)
            contrib = fe.contribution(ld.sig)
            ch = next(iter(contrib))
            x = contrib[ch] if ch in UNSMOOTHED else ld.smooth(contrib[ch])
            r = before[ch]
            ok = np.all(np.isfinite(r), axis=1) & np.all(np.isfinite(x), axis=1)
            ax.plot(x[ok].ravel(), r[ok].ravel(), ".", ms=1.5)
            lim = np.nanmax(np.abs(x[ok])) if ok.any() else 1.0
            ax.plot([-lim, lim], [-lim, lim], "k--", lw=0.8)
            ax.set_xlabel(f"fitted {f.name} [{ch}]")
            ax.set_ylabel("nominal residual")
        fig.tight_layout()
        paths.append(out / "regressors.png")
        fig.savefig(paths[-1], dpi=100)
        plt.close(fig)
    return paths
