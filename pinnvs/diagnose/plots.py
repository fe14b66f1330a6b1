"""Figures of a diagnosis: one set for the HTML report, chapter 10 and notebooks.

Every function takes a :class:`~pinnvs.diagnose.explain.Diagnosis` (or an
:class:`~pinnvs.experiments.hidden.ErrorFall`) and returns a :class:`matplotlib.figure.Figure`
made without pyplot (:class:`DiagnosisFigure`: no global state; in a notebook the returned
figure shows itself once, in a script ``fig.savefig(path)``), about 10 in wide (1000 px at the report's 100 dpi), with a
legend and a unit on every axis:

* :func:`plot_residuals`: the model's one-step residual per component over time, the
  held-out part shaded, the noise floor as a band; y-limits from the 1st-99th percentile
  (and the ``±3`` floor band) so that a start-up transient or a glitch cannot flatten the
  rest: points beyond are drawn as triangles at the axis edge and counted;
* :func:`plot_where_it_fails`: the residual binned against each candidate regressor
  (:func:`pinnvs.diagnose.compare.regime_variables`: speed, thrust, thrust rate, tilt,
  altitude, angular rate, marker position in the image), in noise floors (1 = noise), before
  and after the effects were added;
* :func:`plot_effects`: for each significant effect, the residual it explains (the residual of
  the model with all the *other* effects) against its fitted contribution (its regressors
  times the fitted parameters), in the channel's physical unit, with the fitted line;
* :func:`plot_before_after`: the one-step error per channel on the held-out part, before and
  after, with the held-out noise floor;
* :func:`plot_error_fall`: the three measures of one channel's held-out error (raw, beyond
  noise, against a simulator's truth), before and after.

A log without image columns has no image channels, so no image panels (absent, not empty).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from matplotlib.figure import Figure

from .compare import error_by_regime, residuals, rms
from .data import UNSMOOTHED
from .models import AugmentedModel

__all__ = ["DiagnosisFigure", "CHANNEL_LABELS", "ERROR_CHANNELS", "robust_limits", "residual_channels",
           "plot_residuals", "plot_where_it_fails", "plot_effects", "plot_before_after",
           "plot_error_fall"]

#: residual channel -> (what it is, unit, component names)
CHANNEL_LABELS: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "accel_world": ("acceleration, world ENU", "m/s²", ("x", "y", "z")),
    "alpha_body": ("angular acceleration, body FLU", "rad/s²", ("x (roll)", "y (pitch)",
                                                                "z (yaw)")),
    "pixel": ("marker centre in the image", "px", ("u", "v")),
    "pixel_accel": ("corner accelerations in the image", "px/s²",
                    tuple(f"{a}{i}" for i in range(1, 5) for a in "uv")),
}

#: held-out error key (``Diagnosis.error_before``) -> (residual channel, label)
ERROR_CHANNELS: dict[str, tuple[str, str]] = {
    "translational": ("accel_world", "translational"),
    "rotational": ("alpha_body", "rotational"),
    "pixel": ("pixel", "marker centre"),
    "pixel_accel": ("pixel_accel", "corner accelerations"),
}

#: the regime variables "where it fails" shows, in this order (names of
#: :func:`~pinnvs.diagnose.compare.regime_variables`)
REGIME_VARIABLES = ("speed [m/s]", "thrust [N]", "thrust rate [N/s]", "tilt [deg]",
                    "altitude [m]", "angular rate [rad/s]", "pixel radius [px]")

_WIDTH_IN = 10.0                 # 1000 px at 100 dpi
_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
            "tab:pink", "tab:olive")
_CHANNEL_COLOURS = {"accel_world": "tab:blue", "alpha_body": "tab:orange",
                    "pixel": "tab:green", "pixel_accel": "tab:purple"}
_HELD_COLOUR = "#fff3d6"


class DiagnosisFigure(Figure):
    """A :class:`matplotlib.figure.Figure` that shows itself in a notebook (``_repr_png_``:
    made without pyplot, no backend registers it) at the report's resolution."""

    def _repr_png_(self) -> bytes:
        import io
        buf = io.BytesIO()
        self.savefig(buf, format="png", dpi=100)
        return buf.getvalue()


def _figure(height_in: float, width_in: float = _WIDTH_IN) -> Figure:
    return DiagnosisFigure(figsize=(width_in, height_in), layout="constrained")


def robust_limits(y: np.ndarray, band: float = 0.0, lo: float = 1.0, hi: float = 99.0,
                  margin: float = 0.12) -> tuple[float, float]:
    """Axis limits from the ``lo``-``hi`` percentiles of the finite values of ``y`` (any
    shape), widened to hold ``±band`` (a noise-floor band) and by ``margin`` of the span: a
    start-up transient or a glitch a hundred times the rest does not set the scale."""
    v = np.asarray(y, dtype=float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return (-1.0, 1.0) if band <= 0 else (-1.5 * band, 1.5 * band)
    a, b = np.percentile(v, [lo, hi])
    if band > 0:
        a, b = min(a, -band), max(b, band)
    span = b - a
    if span <= 0:
        span = max(abs(a), 1.0)
    return float(a - margin * span), float(b + margin * span)


def _mark_beyond(ax, x: np.ndarray, y: np.ndarray, ylim: tuple[float, float], colour,
                 unit: str) -> int:
    """Draw the points of ``y`` beyond ``ylim`` as triangles at the axis edge; return their
    number."""
    lo, hi = ylim
    n = 0
    for side, m, mk in ((hi, y > hi, "^"), (lo, y < lo, "v")):
        m = m & np.isfinite(y)
        if m.any():
            ax.plot(x[m], np.full(m.sum(), side), mk, ms=4, color=colour, clip_on=False,
                    zorder=5)
            n += int(m.sum())
    return n


def residual_channels(d, model=None) -> dict[str, np.ndarray]:
    """The residual channels of ``model`` (default: the diagnosis's base model) that hold
    data: measured minus predicted, smoothed as the diagnosis compares them; a channel that
    is NaN throughout (the marker never in view) is left out."""
    res = residuals(d.data, model if model is not None else d.model_before)
    return {ch: r for ch, r in res.items() if np.isfinite(r).any()}


def _shade_held_out(ax, d, label: bool) -> None:
    t = d.data.sig.t
    ax.axvspan(t[min(d.split_index, len(t) - 1)], t[-1], color=_HELD_COLOUR, zorder=0,
               label="held out (never fitted)" if label else None)


def plot_residuals(d, model=None, channels: Sequence[str] | None = None,
                   title: str | None = None) -> Figure:
    """The one-step residual (measured minus predicted) of ``model`` (default: the base model
    the diagnosis started from) per component over time, one panel per channel.

    The held-out part is shaded; the grey band is ``±3`` noise floors (the largest
    component's floor, :attr:`LogData.floor`); y-limits come from :func:`robust_limits` and
    the points beyond them are drawn as triangles at the edge, their number and the largest
    absolute value written in the panel (a start-up transient marked, not setting the scale).
    """
    model = model if model is not None else d.model_before
    res = residual_channels(d, model)
    chans = [c for c in (channels or res) if c in res]
    t = d.data.sig.t
    fig = _figure(max(2.5 * len(chans), 2.8) + 0.4)
    axes = fig.subplots(len(chans), 1, sharex=True, squeeze=False)[:, 0]
    for i, (ax, ch) in enumerate(zip(axes, chans)):
        what, unit, comps = CHANNEL_LABELS[ch]
        r = res[ch]
        _shade_held_out(ax, d, label=i == 0)
        fl = 3.0 * float(np.max(d.data.floor[ch]))
        ax.axhspan(-fl, fl, color="0.88", zorder=0.5, label="±3 noise floors")
        ylim = robust_limits(r, band=fl)
        ylim = (ylim[0], ylim[1] + 0.22 * (ylim[1] - ylim[0]))    # headroom for the legend
        n_out = 0
        lw = 0.7 if r.shape[1] <= 3 else 0.5
        for j in range(r.shape[1]):
            col = _COLOURS[j % len(_COLOURS)]
            ls = "-" if ch != "pixel_accel" or j % 2 == 0 else "--"
            ax.plot(t, r[:, j], lw=lw, color=col, ls=ls, label=comps[j])
            n_out += _mark_beyond(ax, t, r[:, j], ylim, col, unit)
        ax.set_ylim(*ylim)
        ax.set_ylabel(f"{ch}\n[{unit}]")
        ax.set_title(f"{what}", fontsize=9, loc="left")
        if n_out:
            big = float(np.nanmax(np.abs(r)))
            ax.text(0.995, 0.03, f"{n_out} samples beyond the axis (triangles), "
                    f"largest |residual| {big:.3g} {unit}", transform=ax.transAxes,
                    ha="right", va="bottom", fontsize=8, color="0.25",
                    bbox=dict(fc="white", ec="none", alpha=0.8, pad=1))
        ax.legend(fontsize=8, ncol=min(r.shape[1] + 2, 6), loc="upper left",
                  framealpha=0.85)
        ax.margins(x=0)
        ax.set_xlabel("t [s]", fontsize=9, labelpad=1)      # every panel: time and unit
        ax.tick_params(labelbottom=True, labelsize=8.5)
    fig.suptitle(title or f"one-step residual of the {model.name} model "
                 f"(measured minus predicted)", fontsize=11)
    return fig


def plot_where_it_fails(d, models=None, bins: int = 8,
                        variables: Sequence[str] = REGIME_VARIABLES) -> Figure:
    """The RMS residual per component binned (quantiles) against each candidate regressor
    (:func:`~pinnvs.diagnose.compare.error_by_regime`), in noise floors: 1 (the dotted line)
    is noise, a slope says along which variable the model fails. One line per channel, solid
    for the first model (default: the base model), dashed for the second (default: the model
    with the effects found); variables the log does not hold (no marker in view) are left
    out."""
    models = models if models is not None else (d.model_before, d.model_after)
    tables = [error_by_regime(d.data, m, bins=bins) for m in models]
    have = set(tables[0]["variable"]) if len(tables[0]) else set()
    vars_ = [v for v in variables if v in have]
    ncol = min(4, max(len(vars_), 1))
    nrow = max(1, int(np.ceil(len(vars_) / ncol)))
    fig = _figure(2.5 * nrow + 0.9)
    axes = fig.subplots(nrow, ncol, squeeze=False).ravel()
    top = max((float(np.max(r)) for tb in tables for r in tb["rms_per_bin"]), default=1.0)
    log_y = top > 8.0
    for ax, var in zip(axes, vars_):
        for k, (tb, m) in enumerate(zip(tables, models)):
            for _, row in tb[tb["variable"] == var].iterrows():
                ch = row["channel"]
                ax.plot(row["centres"], row["rms_per_bin"], "o-" if k == 0 else "s--",
                        ms=3.5 if k == 0 else 3, lw=1.2 if k == 0 else 1.0,
                        color=_CHANNEL_COLOURS.get(ch, "k"), alpha=1.0 if k == 0 else 0.75)
        ax.axhline(1.0, color="0.3", ls=":", lw=1.0)
        t0 = tables[0][tables[0]["variable"] == var]
        if len(t0):
            best = t0.iloc[int(np.argmax(t0["trend"].to_numpy()))]
            ax.set_title(f"trend {best['trend']:.2g} floors ({best['channel']})", fontsize=8)
        ax.set_xlabel(var)
        ax.set_ylabel("RMS residual\n[noise floors]", fontsize=8)
        if log_y:
            ax.set_yscale("log")
        ax.tick_params(labelsize=8)
    for ax in axes[len(vars_):]:
        fig.delaxes(ax)
    # one legend for the figure: channels by colour, models by line style
    from matplotlib.lines import Line2D
    chans = sorted({ch for tb in tables for ch in tb["channel"]},
                   key=list(CHANNEL_LABELS).index) if len(tables[0]) else []
    handles = [Line2D([], [], color=_CHANNEL_COLOURS.get(c, "k"), lw=2,
                      label=f"{c} [{CHANNEL_LABELS[c][1]}]") for c in chans]
    handles += [Line2D([], [], color="0.2", ls=ls, marker=mk, ms=4, label=m.name)
                for m, ls, mk in zip(models, ("-", "--"), ("o", "s"))]
    handles.append(Line2D([], [], color="0.3", ls=":", label="noise floor (1)"))
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 4),
               fontsize=8)
    fig.suptitle("where the model fails: RMS residual binned along each candidate regressor",
                 fontsize=11)
    return fig


def _effect_channels(d, fe) -> list[tuple[str, np.ndarray]]:
    """The channels an effect acts in: ``(channel, contribution filtered as the residual
    is, its RMS in noise floors)``, largest first."""
    ld = d.data
    out = []
    for ch, x in fe.contribution(ld.sig).items():
        if ch not in ld.meas:
            continue
        x = np.asarray(x, dtype=float)
        if ch == "pixel" and ld.sig.pixel_ok is not None:
            x = np.where(ld.sig.pixel_ok[:, None], x, np.nan)
        x = x if ch in UNSMOOTHED else ld.smooth(x)
        size = rms(x.reshape(-1)) / float(np.max(ld.floor[ch]))
        if np.isfinite(size) and size > 0:
            out.append((ch, x, size))
    out.sort(key=lambda c: -c[2])
    return out


def plot_effects(d, max_channels: int = 2) -> Figure | None:
    """For each significant effect, the residual it explains against its fitted contribution.

    In each channel the effect acts in (its ``max_channels`` largest, relative to the noise
    floor), the y-axis is the residual of the model with all the *other* effects found, the
    x-axis the effect's contribution (its regressors times the fitted parameters, filtered as
    the residual is), both in the channel's unit, every component it moves a set of points
    (fitted part light, held-out part dark); the fitted line is ``y = x``, and the legend gives
    the least-squares slope on the held-out part (1 when the fit holds there). An effect
    whose contribution hardly varies (a constant force) is shown over time instead: its
    residual and the contribution, which the fit sets to the residual's mean.
    ``None`` when nothing is significant.
    """
    sig = [f for f in d.findings if f.significant]
    fitted = {fe.name: fe for fe in d.fitted}
    sig = [f for f in sig if f.name in fitted]
    if not sig:
        return None
    panels = []
    for f in sig:
        fe = fitted[f.name]
        others = AugmentedModel(d.model_before, [o for o in d.fitted if o.name != f.name])
        res = residuals(d.data, others)
        # its largest channel, and further ones where it stands above their noise floor
        for i, (ch, x, size) in enumerate(_effect_channels(d, fe)[:max_channels]):
            if ch in res and (i == 0 or size >= 1.0):
                panels.append((f, ch, x, res[ch]))
    ncol = min(3, len(panels))
    nrow = int(np.ceil(len(panels) / ncol))
    fig = _figure(3.4 * nrow + 0.5, width_in=min(_WIDTH_IN, max(6.5, 3.4 * ncol)))
    axes = fig.subplots(nrow, ncol, squeeze=False).ravel()
    t = d.data.sig.t
    held = np.arange(len(t)) >= d.split_index
    for ax, (f, ch, x, r) in zip(axes, panels):
        _, unit, comps = CHANNEL_LABELS[ch]
        pars = ", ".join(f"{k}={v:.3g}" + (f" {f.units[k]}" if f.units.get(k, "-") != "-"
                                            else "") for k, v in list(f.params.items())[:2])
        moving = [j for j in range(x.shape[1]) if np.nanstd(x[:, j]) > 1e-9]
        spread = max((float(np.nanstd(x[:, j])) for j in moving), default=0.0)
        level = float(np.nanmax(np.abs(np.nanmean(x, axis=0))))
        constant = spread < 0.05 * max(level, 1e-12)
        if constant:          # a constant contribution: residual and contribution over time
            js = [j for j in range(x.shape[1]) if np.nanmax(np.abs(x[:, j])) > 1e-9]
            _shade_held_out(ax, d, label=True)
            for j in js:
                col = _COLOURS[j % len(_COLOURS)]
                ax.plot(t, r[:, j], lw=0.6, color=col, alpha=0.8,
                        label=f"{comps[j]} residual without it")
                ax.plot(t, x[:, j], lw=1.6, color="k", label=f"{comps[j]} {f.name} (fitted)")
            yl = robust_limits(np.concatenate([r[:, js], x[:, js]]), lo=0.5, hi=99.5)
            ax.set_ylim(yl[0], yl[1] + 0.35 * (yl[1] - yl[0]))
            ax.set_xlabel("t [s]")
            ax.set_ylabel(f"{ch} [{unit}]")
        else:
            xs_all = []
            for j in moving:
                col = _COLOURS[j % len(_COLOURS)]
                ok = np.isfinite(x[:, j]) & np.isfinite(r[:, j])
                ax.plot(x[ok & ~held, j], r[ok & ~held, j], ".", ms=1.5, color=col, alpha=0.25)
                ax.plot(x[ok & held, j], r[ok & held, j], ".", ms=2, color=col, alpha=0.7,
                        label=comps[j])
                xs_all.append(x[ok, j])
            xa = np.concatenate(xs_all) if xs_all else np.zeros(1)
            lim = robust_limits(xa, lo=0.5, hi=99.5, margin=0.05)
            ax.plot(lim, lim, "k-", lw=1.2, label="fit: y = x")
            xh = np.concatenate([x[held & np.isfinite(x[:, j]) & np.isfinite(r[:, j]), j]
                                 for j in moving]) if moving else np.zeros(0)
            rh = np.concatenate([r[held & np.isfinite(x[:, j]) & np.isfinite(r[:, j]), j]
                                 for j in moving]) if moving else np.zeros(0)
            if len(xh) > 3 and np.sum(xh ** 2) > 0:
                slope = float(np.sum(xh * rh) / np.sum(xh ** 2))
                ax.plot([], [], " ", label=f"held-out slope {slope:.2f}")
            ax.set_xlim(*lim)
            yv = np.concatenate([r[:, j] for j in moving]) if moving else r.ravel()
            ax.set_ylim(*robust_limits(np.concatenate([yv, xa]), lo=0.5, hi=99.5))
            ax.set_xlabel(f"{f.name} contribution [{unit}]")
            ax.set_ylabel(f"residual without it [{unit}]")
        ax.set_title(f"{f.name} ({ch}): {pars}", fontsize=8)
        ax.legend(fontsize=7, loc="upper left", markerscale=3, framealpha=0.85)
        ax.tick_params(labelsize=8)
    for ax in axes[len(panels):]:
        fig.delaxes(ax)
    fig.suptitle("each effect found against the residual it explains "
                 "(light: fitted part, dark: held out)", fontsize=11)
    return fig


def _error_series(ch: str, r: np.ndarray) -> np.ndarray:
    """Per interval, the quantity whose RMS is the channel's held-out error: the norm of the
    residual vector, or for the corners the RMS over their eight components."""
    return np.sqrt(np.mean(r ** 2, axis=1)) if ch == "pixel_accel" \
        else np.linalg.norm(r, axis=1)


def plot_before_after(d, channels: Sequence[str] | None = None) -> Figure:
    """The one-step error per channel over the held-out part, before (the base model) and
    after (with the effects found), with the held-out noise floor (:attr:`Diagnosis.
    heldout_floor`, dotted): a right model's error lies along it. The legend gives each
    model's RMS error (:attr:`Diagnosis.error_before` / ``error_after``); samples the diagnosis
    left out as outliers are marked and not counted. Channels without data (no marker in
    view) are left out."""
    before = residual_channels(d, d.model_before)
    after = residual_channels(d, d.model_after)
    keys = [k for k in (channels or ERROR_CHANNELS) if k in d.error_before
            and np.isfinite(d.error_before[k]) and ERROR_CHANNELS[k][0] in before]
    t = d.data.sig.t
    held = np.arange(len(t)) >= d.split_index
    rows = d.test_rows if d.test_rows is not None else held
    ncol = 2 if len(keys) > 1 else 1
    nrow = int(np.ceil(len(keys) / ncol))
    fig = _figure(2.7 * nrow + 0.5)
    axes = fig.subplots(nrow, ncol, squeeze=False).ravel()
    for ax, k in zip(axes, keys):
        ch, label = ERROR_CHANNELS[k]
        unit = CHANNEL_LABELS[ch][1]
        eb, ea = _error_series(ch, before[ch]), _error_series(ch, after[ch])
        ax.plot(t[held], eb[held], lw=0.8, color="tab:red",
                label=f"{d.model_before.name}: RMS {d.error_before[k]:.3g}")
        ax.plot(t[held], ea[held], lw=0.8, color="tab:blue",
                label=f"{d.model_after.name}: RMS {d.error_after[k]:.3g}")
        fl = d.heldout_floor.get(k, np.nan)
        if np.isfinite(fl):
            ax.axhline(fl, color="0.25", ls=":", lw=1.2, label=f"noise floor {fl:.3g}")
        # limits from the samples the error counts (an outlier left out cannot set them)
        lo, hi = robust_limits(np.concatenate([eb[rows], ea[rows]]), lo=0.0, hi=99.0)
        hi = max(hi, 1.3 * fl if np.isfinite(fl) else hi)
        ylim = (0.0, 1.45 * hi)          # headroom for the legend
        n = _mark_beyond(ax, t[held], eb[held], ylim, "tab:red", unit) \
            + _mark_beyond(ax, t[held], ea[held], ylim, "tab:blue", unit)
        out = held & ~rows
        if out.any():
            ax.plot(t[out], np.full(out.sum(), 0.0), "x", color="0.3", ms=4, clip_on=False,
                    label="left out (outlier)")
        ax.set_ylim(*ylim)
        ax.set_xlabel("t [s] (held-out part)")
        ax.set_ylabel(f"{label} error\n[{unit}]")
        if n:
            ax.set_title(f"{n} samples beyond the axis (triangles)", fontsize=8, loc="right")
        ax.legend(fontsize=8, loc="upper left", framealpha=0.85)
        ax.margins(x=0)
        ax.tick_params(labelsize=8.5)
    for ax in axes[len(keys):]:
        fig.delaxes(ax)
    fig.suptitle("one-step error on the held-out part, before and after the effects found",
                 fontsize=11)
    return fig


def plot_error_fall(fall, title: str | None = None) -> Figure:
    """Bars of the three measures of one channel's held-out error
    (:class:`~pinnvs.experiments.hidden.ErrorFall`): raw, beyond the noise floor, and against
    the simulator's exact states, before and after; the held-out floor dotted."""
    ch = ERROR_CHANNELS.get(fall.channel, (fall.channel, fall.channel))[0]
    unit = CHANNEL_LABELS.get(ch, ("", "-", ()))[1]
    labels = ["raw", "beyond noise", "against the truth"]
    before = [fall.raw_before, fall.beyond_before, fall.true_before]
    after = [fall.raw_after, fall.beyond_after, fall.true_after]
    x = np.arange(3)
    fig = _figure(3.0, width_in=6.4)
    ax = fig.subplots()
    ax.bar(x - 0.2, before, 0.4, label="nominal", color="tab:red")
    ax.bar(x + 0.2, after, 0.4, label="with the effects found", color="tab:blue")
    ax.axhline(fall.floor, color="0.3", ls=":", lw=1.2, label="held-out noise floor")
    ax.set_xticks(x, labels)
    ax.set_ylabel(f"{fall.channel} [{unit}]")
    ax.set_title(title or f"{fall.channel}: held-out error, three measures", fontsize=9)
    ax.set_ylim(0, 1.35 * max(before + after + [fall.floor]))
    ax.legend(fontsize=7.5, ncol=3, loc="upper center")
    return fig
