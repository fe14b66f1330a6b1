"""The diagnosis report: one self-contained HTML page a user opens offline.

``python -m pinnvs diagnose LOG --report DIR`` writes ``DIR/index.html`` (:func:`write_report`),
a single file with nothing to fetch: the figures of :mod:`pinnvs.diagnose.plots` inlined as
base64 PNG, the style inline, no script, font or stylesheet from anywhere. It holds, top to
bottom:

1. the log's name, length, rate and channels;
2. the whole-log verdict (``Diagnosis.verdict`` where the diagnosis has one; otherwise a
   summary of what was found and what is left beyond the noise floor);
3. the ranked effects table: status, explained share of the held-out residual, parameters
   ± one bootstrap standard deviation with units, and why an effect is "cannot tell",
   "not significant", "ambiguous" or has undetermined terms;
4. the held-out RMS one-step error per channel: before, after, the noise floor, and the
   error beyond noise before and after;
5. the figures, each in a ``<figure>`` with a numbered ``<figcaption>``: residuals over time,
   where the model fails, each effect against the residual it explains, before/after.

A log without image columns gets no image panels (the channels are absent, not empty). A log
that is not diagnosed (a PX4 log of a vehicle that never leaves the ground) gets a page that
says why (:func:`write_notice`).
"""
from __future__ import annotations

import base64
import html
import io
from pathlib import Path

import numpy as np

from ..atomic import write_text_atomic
from . import plots

__all__ = ["render_html", "write_report", "report_figures", "verdict_text", "render_notice",
           "write_notice"]

#: the dpi figures are rendered at: 10 in wide -> 1000 px, the page's content width
DPI = 100

_STATUS_CLASS = {"significant": "sig", "ambiguous": "amb", "not significant": "ns",
                 "cannot tell": "ct", "unavailable": "na", "out of bounds": "na",
                 "cancels": "na", "worsens": "na"}

_CSS = """
body{font-family:-apple-system,"Segoe UI",Helvetica,Arial,sans-serif;margin:0;
 background:#f6f7f9;color:#1d2330;line-height:1.45}
main{max-width:1040px;margin:0 auto;padding:20px 20px 48px;background:#fff;
 box-sizing:border-box}
h1{font-size:1.55em;margin:.2em 0 .1em}h2{font-size:1.2em;margin:1.6em 0 .5em;
 border-bottom:1px solid #dde1e7;padding-bottom:.2em}
.meta{color:#4a5263;font-size:.92em;margin:0 0 .8em}
.verdict{border-left:6px solid #3b6fb6;background:#eef3fb;padding:.7em 1em;margin:1em 0;
 font-size:1.05em}
.v-ok{border-color:#2e8b57;background:#eaf6ee}.v-part{border-color:#c98a00;background:#fdf4e3}
.v-bad{border-color:#b03a2e;background:#fbeceb}
.verdict b{font-size:1.1em}.verdict ul{margin:.3em 0 .2em 1.1em;padding:0}
.verdict p{margin:.4em 0 0;font-size:.92em;color:#333a48}
table{border-collapse:collapse;width:100%;font-size:.88em;margin:.4em 0}
th,td{border-bottom:1px solid #e3e6eb;padding:4px 6px;text-align:left;vertical-align:top}
th{background:#f0f2f5;font-weight:600}td.num{text-align:right;font-variant-numeric:tabular-nums;
 white-space:nowrap}
td.par{white-space:nowrap;font-variant-numeric:tabular-nums}
.badge{display:inline-block;padding:1px 7px;border-radius:9px;font-size:.85em;
 white-space:nowrap}
.sig{background:#d6f0dc;color:#11612a}.amb{background:#fde9c8;color:#7a4b00}
.ns{background:#eceef1;color:#4a5263}.ct{background:#e6eefb;color:#244f8f}
.na{background:#f3e3e3;color:#7d2b2b}
.note{color:#4a5263;font-size:.92em}
figure{margin:1.2em 0;padding:0}figure img{max-width:100%;height:auto;
 display:block;border:1px solid #e3e6eb}
figcaption{font-size:.9em;color:#333a48;margin-top:.35em}
footer{margin-top:2em;font-size:.82em;color:#5a6273}
"""


def _esc(x) -> str:
    return html.escape(str(x), quote=True)


def _fmt(v: float, digits: int = 4) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{v:.{digits}g}"


# -------------------------------------------------------------------------------------------
def verdict_text(d) -> tuple[str, list[str], str]:
    """``(headline, reasons, detail)`` of the whole-log verdict.

    ``Diagnosis.verdict`` (:mod:`pinnvs.diagnose.verdict`: explained / partly unexplained /
    not explained by the catalog, with its reasons) is used where the diagnosis has one: an
    object with a ``verdict`` (or ``label`` / ``status``) string and a ``reasons`` list, or a
    plain string. The detail names the effects found and what is left beyond the noise
    floor per channel; without a verdict, the headline is that summary."""
    v = getattr(d, "verdict", None)
    if callable(v):
        v = v()
    sig = d.significant
    if sig:
        found = (f"{len(sig)} effect{'s' if len(sig) > 1 else ''} of the catalog found: "
                 + ", ".join(f"{f.name} ({100 * f.explained_fraction:.0f} % of the held-out "
                             f"residual power it acts on)" for f in sig) + ".")
    else:
        found = "No effect of the catalog is significant on this log."
    left = _left_beyond_noise(d)
    if v is None:
        return found, [], left
    if isinstance(v, str):
        return f"Verdict: {v}", [], " ".join(x for x in (found, left) if x)
    label = next((getattr(v, a) for a in ("verdict", "label", "status")
                  if isinstance(getattr(v, a, None), str)), None)
    reasons = getattr(v, "reasons", None)
    reasons = [str(r) for r in reasons] if isinstance(reasons, (list, tuple)) else []
    if label is None:
        text = getattr(v, "text", None)
        label = text() if callable(text) else str(v)
    return f"Verdict: {label}", reasons, " ".join(x for x in (found, left) if x)


def _verdict_class(headline: str) -> str:
    h = headline.lower()
    return ("v-bad" if "not explained" in h else "v-part" if "partly" in h or "unexplained" in h
            else "v-ok" if "verdict: explained" in h else "")


def _left_beyond_noise(d) -> str:
    parts = []
    for k, (ch, label) in plots.ERROR_CHANNELS.items():
        e = d.error_beyond_noise_after.get(k, np.nan)
        fl = d.heldout_floor.get(k, np.nan)
        if not (np.isfinite(e) and np.isfinite(fl) and fl > 0):
            continue
        unit = plots.CHANNEL_LABELS[ch][1]
        parts.append(f"{label} {_fmt(e, 3)} {unit} ({e / fl:.2f} of its floor "
                     f"{_fmt(fl, 3)} {unit})")
    if not parts:
        return ""
    return ("Held-out error beyond the noise floor with the effects found: "
            + "; ".join(parts) + ".")


# -------------------------------------------------------------------------------------------
def report_figures(d) -> list[tuple[str, object]]:
    """The report's figures, in page order: ``(caption, matplotlib Figure)``."""
    out = []
    ch = plots.residual_channels(d)
    names = ", ".join(f"{c} [{plots.CHANNEL_LABELS[c][1]}]" for c in ch)
    out.append((f"One-step residual of the {d.model_before.name} model, measured minus "
                f"predicted, per component over time ({names}). Grey band: ±3 noise floors "
                f"(estimated from the log); shaded: the held-out last 30 %, never used to fit. "
                f"The y-axes span the 1st-99th percentile: samples beyond (a start-up "
                f"transient, a glitch) are drawn as triangles at the edge and counted.",
                plots.plot_residuals(d)))
    out.append(("Where the model fails: the RMS residual of each channel binned (quantiles) "
                "along each candidate regressor, in noise floors (1, dotted, is noise). Solid: "
                f"the {d.model_before.name} model; dashed: {d.model_after.name}. A rising "
                "line says along which variable the model misses something.",
                plots.plot_where_it_fails(d)))
    fe = plots.plot_effects(d)
    if fe is not None:
        out.append(("Each significant effect against the residual it explains: the residual "
                    "of the model with all the other effects found, against this effect's "
                    "fitted contribution (its regressors times the fitted parameters, "
                    "filtered as the residual is), in the channel's unit. The line is the fit "
                    "(y = x); the held-out slope is 1 where the fit holds on data it never "
                    "saw. A constant contribution is shown over time.", fe))
    out.append(("One-step error per channel on the held-out part, before and after adding "
                "the effects found, with the held-out noise floor (dotted): a model that "
                "explains the log runs along the floor. The legend gives each model's RMS "
                "error; samples left out as outliers are marked ×.",
                plots.plot_before_after(d)))
    return out


def _png_base64(fig) -> str:
    """The figure as base64 PNG at :data:`DPI`, reduced to a 256-colour palette (plots have
    few colours; the page is about 2.5x smaller, the lines look the same)."""
    from PIL import Image
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    buf.seek(0)
    im = Image.open(buf).convert("RGB").quantize(colors=256, method=Image.Quantize.FASTOCTREE,
                                                 dither=Image.Dither.NONE)
    out = io.BytesIO()
    im.save(out, format="PNG", optimize=True)
    return base64.b64encode(out.getvalue()).decode("ascii")


def _log_summary(d, log_name: str | None) -> tuple[str, str]:
    sig = d.data.sig
    t = sig.t
    dur = float(np.sum(sig.dt))
    rate = 1.0 / float(np.median(sig.dt))
    has_img = "pixel" in d.data.meas or "pixel_accel" in d.data.meas
    shown = plots.residual_channels(d)
    name = log_name or "flight log"
    chans = ", ".join(f"{plots.CHANNEL_LABELS[c][0]} [{plots.CHANNEL_LABELS[c][1]}]"
                      for c in shown if c in plots.CHANNEL_LABELS)
    if has_img and not any(c in shown for c in ("pixel", "pixel_accel")):
        has_img = False
        why_no_img = " The marker is never in view: no image channels."
    else:
        why_no_img = " The log has no image columns: no image channels."
    held_t = float(t[min(d.split_index, len(t) - 1)])
    line = (f"{len(sig) + 1} rows, {dur:.1f} s at {rate:.0f} Hz "
            f"({t[0] - sig.dt[0] / 2:.2f}–{t[-1] + sig.dt[-1] / 2:.2f} s); "
            f"fitted on the first 70 % ({d.n_fit} intervals), errors measured on the "
            f"held-out last 30 % (from t = {held_t:.2f} s, {d.n_test} intervals). "
            f"Channels compared: {chans}." + ("" if has_img else why_no_img))
    return name, line


def _effects_table(d) -> str:
    rows = ["<table><thead><tr><th>#</th><th>effect</th><th>status</th>"
            "<th>share</th><th>parameters (± 1 sd)</th><th>why / note</th></tr></thead><tbody>"]
    for i, f in enumerate(d.findings, 1):
        cls = _STATUS_CLASS.get(f.status, "ns")
        if f.params:
            ps = "<br>".join(
                f"{_esc(k)} = {_fmt(v)}"
                + (f" ± {_fmt(f.std[k], 2)}" if k in f.std else "")
                + (f" {_esc(f.units[k])}" if f.units.get(k, "-") not in ("-", "") else "")
                for k, v in f.params.items())
        else:
            ps = "–"
        note = _esc(f.message) if f.message else ""
        share = "–" if f.status == "unavailable" else f"{100 * f.explained_fraction:.1f} %"
        rows.append(f"<tr><td class='num'>{i}</td><td><b>{_esc(f.name)}</b></td>"
                    f"<td><span class='badge {cls}'>{_esc(f.status)}</span></td>"
                    f"<td class='num'>{share}</td><td class='par'>{ps}</td>"
                    f"<td class='note'>{note}</td></tr>")
    rows.append("</tbody></table>")
    return "\n".join(rows)


def _verdict_channels(d) -> dict:
    """The verdict's judgement per error channel (``Verdict.channels``), where there is one."""
    ch = getattr(getattr(d, "verdict", None), "channels", None)
    return ch if isinstance(ch, dict) else {}


def _judged(entry: dict) -> str:
    if not isinstance(entry, dict) or "explained" not in entry:
        return "–"
    ratio = entry.get("ratio", np.nan)
    word = "explained" if entry["explained"] else "unexplained"
    return f"{word} ({ratio:.2g}× its floor)" if np.isfinite(ratio) else word


def _errors_table(d) -> str:
    judged = _verdict_channels(d)
    rows = ["<table><thead><tr><th>channel</th><th>unit</th><th>before</th><th>after</th>"
            "<th>noise floor</th><th>beyond noise, before</th><th>beyond noise, after</th>"
            "<th>fall beyond noise</th>" + ("<th>verdict</th>" if judged else "")
            + "</tr></thead><tbody>"]
    for k, (ch, label) in plots.ERROR_CHANNELS.items():
        if k not in d.error_before or not np.isfinite(d.error_before[k]):
            continue
        unit = plots.CHANNEL_LABELS[ch][1]
        bb = d.error_beyond_noise_before.get(k, np.nan)
        ba = d.error_beyond_noise_after.get(k, np.nan)
        fall = f"{100 * (1 - ba / bb):.0f} %" if np.isfinite(bb) and bb > 0 and \
            np.isfinite(ba) else "–"
        rows.append(f"<tr><td>{_esc(label)}</td><td>{_esc(unit)}</td>"
                    f"<td class='num'>{_fmt(d.error_before[k])}</td>"
                    f"<td class='num'>{_fmt(d.error_after.get(k, np.nan))}</td>"
                    f"<td class='num'>{_fmt(d.heldout_floor.get(k, np.nan))}</td>"
                    f"<td class='num'>{_fmt(bb)}</td><td class='num'>{_fmt(ba)}</td>"
                    f"<td class='num'>{fall}</td>"
                    + (f"<td>{_esc(_judged(judged.get(k)))}</td>" if judged else "")
                    + "</tr>")
    rows.append("</tbody></table>")
    return "\n".join(rows)


def render_html(d, log_name: str | None = None, figures=None) -> str:
    """The report page of diagnosis ``d`` as one HTML string (see the module docstring).
    ``figures``: ``(caption, Figure)`` pairs (default :func:`report_figures`)."""
    from .. import __version__
    figures = report_figures(d) if figures is None else figures
    name, line = _log_summary(d, log_name)
    head, reasons, detail = verdict_text(d)
    why = ("<ul>" + "".join(f"<li>{_esc(r)}</li>" for r in reasons) + "</ul>") if reasons else ""
    figs = []
    for i, (cap, fig) in enumerate(figures, 1):
        figs.append(f"<figure id='fig-{i}'><img alt='Figure {i}' "
                    f"src='data:image/png;base64,{_png_base64(fig)}'>"
                    f"<figcaption><b>Figure {i}.</b> {_esc(cap)}</figcaption></figure>")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>Diagnosis: {_esc(name)}</title>
<style>{_CSS}</style></head>
<body><main>
<h1>Diagnosis of {_esc(name)}</h1>
<p class="meta">{_esc(line)}</p>
<div class="verdict {_verdict_class(head)}"><b>{_esc(head)}</b>{why}<p>{_esc(detail)}</p></div>
<h2>Effects, ranked</h2>
<p class="note">Each effect of the catalog tried against the residual of the
{_esc(d.model_before.name)} model. <i>share</i>: the held-out residual power (in the channels
the effect acts on) that adding it to the other effects found removes, over that power before
any effect. Parameters ± one standard deviation (block bootstrap).
<i>significant</i>: above the noise floor, validated across the flight and on the held-out
part; <i>cannot tell</i>: the flight does not excite it (the note names a flight that
would); <i>out of bounds</i>, <i>cancels</i>, <i>worsens</i> (raises another channel's
held-out error): not a finding, but evidence of something the catalog lacks.</p>
{_effects_table(d)}
<h2>Held-out RMS one-step error, before and after</h2>
<p class="note">Before: {_esc(d.model_before.name)}; after: {_esc(d.model_after.name)}.
The noise floor is estimated on the held-out rows from the log alone; no model removes it.
The error beyond noise is sqrt(max(error² − floor², 0)): what a model can still remove.</p>
{_errors_table(d)}
<h2>Figures</h2>
{''.join(figs)}
<footer>pinnvs {_esc(__version__)} · <code>python -m pinnvs diagnose</code> · smoothing
window {d.smooth_s:g} s · this page is self-contained and needs no network.</footer>
</main></body></html>
"""


def render_notice(log_name: str, headline: str, reasons=(), log=None) -> str:
    """A report page for a log that is not diagnosed (a vehicle never airborne): its name,
    its length where ``log`` (a :class:`~pinnvs.logs.FlightLog`) is given, the headline and
    the reasons; same style, nothing external."""
    from .. import __version__
    line = ""
    if log is not None and len(log) > 1:
        t = log.t
        line = (f"{len(log)} rows, {t[-1] - t[0]:.1f} s at "
                f"{1.0 / float(np.median(np.diff(t))):.0f} Hz.")
    why = "".join(f"<li>{_esc(r)}</li>" for r in reasons)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>Diagnosis: {_esc(log_name)}</title>
<style>{_CSS}</style></head>
<body><main>
<h1>Diagnosis of {_esc(log_name)}</h1>
<p class="meta">{_esc(line)}</p>
<div class="verdict v-part"><b>Verdict: {_esc(headline)}</b>{f"<ul>{why}</ul>" if why else ""}
<p>Nothing was diagnosed: no effects, errors or figures.</p></div>
<footer>pinnvs {_esc(__version__)} · <code>python -m pinnvs diagnose</code> · this page is
self-contained and needs no network.</footer>
</main></body></html>
"""


def write_notice(out_dir, log_name: str, headline: str, reasons=(), log=None) -> Path:
    """Write :func:`render_notice`'s page to ``out_dir/index.html`` (atomically); its path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "index.html"
    _write_atomic(path, render_notice(log_name, headline, reasons, log))
    return path


def _write_atomic(path: Path, text: str) -> None:
    """Write the page through :func:`pinnvs.atomic.write_text_atomic`, so that an earlier
    report is never left half overwritten."""
    write_text_atomic(path, text)


def write_report(d, out_dir, log_name: str | None = None) -> Path:
    """Write the report page of diagnosis ``d`` to ``out_dir/index.html`` (the folder is made
    if needed; the file is replaced atomically) and return its path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "index.html"
    _write_atomic(path, render_html(d, log_name=log_name))
    return path
