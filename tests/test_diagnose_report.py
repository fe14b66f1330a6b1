"""The diagnosis report (``diagnose LOG --report DIR``): one self-contained offline HTML page.

On our simulator's log with two hidden effects (written to Parquet and run through the command
line), on the same log without its image columns, and on a hand-written CSV log (a rigid body
with rotor drag integrated here, not by our simulator): the page parses, loads nothing from
outside, every figure has a caption, every axis of every figure has a unit, image panels are
absent where the log has no image columns, a start-up transient does not set a panel's scale,
and (where Debian's Chromium is installed) the page renders non-blank within 1280 px.
"""
from __future__ import annotations

import base64
import io
import json
import re
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from bs4 import BeautifulSoup
from PIL import Image

from pinnvs.cli import main
from pinnvs.diagnose import diagnose, plots
from pinnvs.experiments.hidden import hidden_flight
from pinnvs.diagnose.report import render_html, report_figures, write_report
from pinnvs.frames import rotmat_to_quat
from pinnvs.logs import IMAGE_COLUMNS, FlightLog, load_log

UNIT = re.compile(r"\[[^\]]+\]")
CHROMIUM = Path("/usr/bin/chromium")


# ---- logs --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def two_effect(tmp_path_factory):
    """A 20 s simulator flight with two hidden effects (a vertical force and a focal-length
    error: one translational, one in the image), through the command line."""
    tmp = tmp_path_factory.mktemp("two")
    hf = hidden_flight(33, names=["vertical_force", "camera_focal"], duration_s=20.0)
    path = hf.log.save(tmp / "two_effects.parquet")
    out = tmp / "report"
    assert main(["diagnose", str(path), "--report", str(out)]) == 0
    d = diagnose(load_log(path))
    return hf, d, out / "index.html"


@pytest.fixture(scope="module")
def no_image(two_effect):
    """The same flight with its image, visibility and target columns dropped."""
    hf, _, _ = two_effect
    df = hf.log.data.drop(columns=[c for c in (*IMAGE_COLUMNS, "visible", "tx", "ty", "tz",
                                               "tvx", "tvy") if c in hf.log.data.columns])
    meta = {k: v for k, v in hf.log.meta.items() if k not in ("f", "width", "height")}
    return diagnose(FlightLog(df, meta))


def _hand_written_csv(folder: Path, k_drag=0.35, k_z=0.15, rate_hz=50.0, sigma_v=0.004, sigma_w=0.002,
                      seed=1) -> Path:
    """A rigid body integrated here (Euler, 20 substeps), rocking in roll and pitch, with
    rotor drag ``-R diag(k, k, k_z) R^T v / m``, written as CSV with its sidecar. The logged
    moments are the ones that give the logged rates' one-step change exactly (Euler's
    equation at the interval's midpoint)."""
    rng = np.random.default_rng(seed)
    m, g, J = 1.8, 9.81, np.array([0.02, 0.02, 0.035])
    dt, n, sub = 1.0 / rate_hz, int(16 * rate_hz), 20

    def attitude(t):
        """Roll, pitch [rad], ``R = R_y(pitch) R_x(roll)`` and body rates [rad/s] at ``t``."""
        a_r, f_r, a_p, f_p = 0.14, 0.27, 0.11, 0.19
        roll, pitch = a_r * np.sin(2 * np.pi * f_r * t), a_p * np.sin(2 * np.pi * f_p * t + 0.7)
        d_roll = a_r * 2 * np.pi * f_r * np.cos(2 * np.pi * f_r * t)
        d_pitch = a_p * 2 * np.pi * f_p * np.cos(2 * np.pi * f_p * t + 0.7)
        cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
        R = np.array([[cp, sr * sp, cr * sp], [0, cr, -sr], [-sp, sr * cp, cr * cp]])
        return roll, pitch, R, np.array([d_roll, d_pitch * cr, -d_pitch * sr])

    p, v = np.array([0.0, 0.0, 3.0]), np.zeros(3)
    rows = []
    for k in range(n):
        tk = k * dt
        roll, pitch, R, w = attitude(tk)
        w1 = attitude(tk + dt)[3]
        T = m * g / (np.cos(roll) * np.cos(pitch)) + 0.4 * np.sin(2 * np.pi * 0.45 * tk)
        w_mid = 0.5 * (w + w1)
        M = J * (w1 - w) / dt + np.cross(w_mid, J * w_mid)
        rows.append([tk, *p, *(v + rng.normal(0, sigma_v, 3)), *rotmat_to_quat(R),
                     *(w + rng.normal(0, sigma_w, 3)), T, *M])
        for i in range(sub):                  # the command held, the attitude moving
            Rs = attitude(tk + (i + 0.5) * dt / sub)[2]
            a = Rs[:, 2] * T / m - np.array([0, 0, g]) \
                - Rs @ (np.array([k_drag, k_drag, k_z]) * (Rs.T @ v)) / m
            p = p + v * dt / sub
            v = v + a * dt / sub
    cols = ["t", "x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz",
            "thrust", "mx", "my", "mz"]
    path = folder / "hand.csv"
    pd.DataFrame(rows, columns=cols).to_csv(path, index=False)
    (folder / "hand.json").write_text(json.dumps({"mass": m, "inertia": J.tolist(), "g": g,
                                                  "dt": dt}))
    return path


@pytest.fixture(scope="module")
def hand_csv(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hand")
    path = _hand_written_csv(tmp)
    out = tmp / "report"
    assert main(["diagnose", str(path), "--report", str(out)]) == 0
    return diagnose(load_log(path)), out / "index.html"


# ---- checks ------------------------------------------------------------------------------
def _external_loads(soup: BeautifulSoup) -> list[str]:
    """Every reference in the page that a browser would fetch from elsewhere."""
    bad = []
    for tag in soup.find_all(True):
        for attr in ("src", "href", "srcset", "poster", "data", "action"):
            val = tag.get(attr)
            if val is None:
                continue
            val = val.strip()
            if re.match(r"(?i)(https?:)?//", val) or not re.match(r"(?i)(data:|#)", val):
                bad.append(f"<{tag.name} {attr}={val[:60]!r}>")
    for tag in soup.find_all(["script", "link", "iframe", "object", "embed"]):
        bad.append(f"<{tag.name}>")
    for style in soup.find_all("style"):
        if re.search(r"(?i)@import|url\(", style.get_text()):
            bad.append("style with @import/url()")
    return bad


def _check_page(path: Path, d) -> BeautifulSoup:
    text = path.read_text(encoding="utf-8")
    soup = BeautifulSoup(text, "html.parser")
    assert not _external_loads(soup), _external_loads(soup)
    # every figure: an inline PNG that decodes, at most the page's width, and a caption
    figs = soup.find_all("figure")
    assert len(figs) >= 3
    for fig in figs:
        cap = fig.find("figcaption")
        assert cap is not None and len(cap.get_text(strip=True)) > 30
        img = fig.find("img")
        src = img["src"]
        assert src.startswith("data:image/png;base64,")
        png = Image.open(io.BytesIO(base64.b64decode(src.split(",", 1)[1])))
        assert 600 <= png.width <= 1000
    # the verdict, the ranked table (one row per finding, in order, with its status), the errors
    verdict = soup.find(class_="verdict")
    assert verdict is not None and len(verdict.get_text(strip=True)) > 20
    for f in d.significant:
        assert f.name in verdict.get_text()
    v = getattr(d, "verdict", None)          # the whole-log verdict, where diagnose gives one
    if v is not None:
        label = v if isinstance(v, str) else v.verdict
        assert f"Verdict: {label}" in verdict.find("b").get_text()
        for r in getattr(v, "reasons", []):
            assert r in verdict.get_text()
    tables = soup.find_all("table")
    rows = tables[0].find("tbody").find_all("tr")
    assert [r.find_all("td")[1].get_text(strip=True) for r in rows] == [f.name for f in
                                                                        d.findings]
    assert [r.find_all("td")[2].get_text(strip=True) for r in rows] == [f.status for f in
                                                                        d.findings]
    for r, f in zip(rows, d.findings):
        if f.status != "significant":
            assert r.find_all("td")[5].get_text(strip=True), f"{f.name}: no reason given"
        for k in f.std:
            assert f"{k} =" in r.get_text() and "±" in r.get_text()
    err = tables[1].find("tbody").find_all("tr")
    assert len(err) == sum(np.isfinite(v) for v in d.error_before.values())
    first = [c.get_text(strip=True) for c in err[0].find_all("td")]
    assert first[:2] == ["translational", "m/s²"]
    assert float(first[2]) == pytest.approx(d.error_before["translational"], rel=1e-3)
    assert float(first[4]) == pytest.approx(d.heldout_floor["translational"], rel=1e-3)
    return soup


def _axes_labels(figs) -> list[tuple[str, str, str]]:
    out = []
    for cap, fig in figs:
        for ax in fig.axes:
            out.append((cap[:40], ax.get_xlabel(), ax.get_ylabel()))
    return out


def _assert_units(figs):
    for cap, xl, yl in _axes_labels(figs):
        assert UNIT.search(xl), f"{cap}: x-axis '{xl}' has no [unit]"
        assert UNIT.search(yl), f"{cap}: y-axis '{yl}' has no [unit]"


# ---- tests -------------------------------------------------------------------------------
def test_simulator_log_page_is_self_contained_captioned_and_has_units(two_effect):
    hf, d, page = two_effect
    assert {"vertical_force", "camera_focal"} <= {f.name for f in d.significant}, d.table()
    soup = _check_page(page, d)
    assert "two_effects.parquet" in soup.find("h1").get_text()
    figs = report_figures(d)
    _assert_units(figs)
    assert len(figs) == len(soup.find_all("figure")) == 4   # the effects figure is there
    # the image channels are shown: pixel panels and the marker-centre error row
    labels = " ".join(yl for _, _, yl in _axes_labels(figs))
    assert "[px]" in labels and "[px/s²]" in labels
    assert "marker centre" in soup.find_all("table")[1].get_text()


def test_effect_figure_holds_the_fit_on_the_held_out_part(two_effect):
    """The camera effect's panel: residual without it against its contribution, the fitted
    line y = x, and the least-squares slope on held-out data near 1 (the fit holds there)."""
    _, d, _ = two_effect
    fig = plots.plot_effects(d)
    pix = [ax for ax in fig.axes if "camera_focal (pixel)" in ax.get_title()]
    assert len(pix) == 1
    ax = pix[0]
    line = next(ln for ln in ax.get_lines() if ln.get_label() == "fit: y = x")
    assert np.allclose(line.get_xdata(), line.get_ydata())
    slope = next(float(t.split()[-1]) for t in (ln.get_label() for ln in ax.get_lines())
                 if t.startswith("held-out slope"))
    assert 0.8 < slope < 1.25


def test_log_without_image_columns_has_no_image_panels(no_image, tmp_path):
    d = no_image
    assert "pixel" not in d.error_before
    page = write_report(d, tmp_path, log_name="no-image")
    soup = _check_page(page, d)
    figs = report_figures(d)
    _assert_units(figs)
    for cap, xl, yl in _axes_labels(figs):
        assert "px" not in xl + yl, (cap, xl, yl)
        assert "pixel" not in xl + yl
    text = soup.get_text()
    assert "marker centre" not in soup.find_all("table")[1].get_text()
    assert "no image columns" in text
    # the vertical force is still found from the translational channel alone
    assert d.findings[0].name == "vertical_force" and d.findings[0].significant


def test_hand_written_csv_page(hand_csv):
    d, page = hand_csv
    assert d.findings[0].name == "linear_drag" and d.findings[0].significant, d.table()
    soup = _check_page(page, d)
    assert "hand.csv" in soup.find("h1").get_text()
    figs = report_figures(d)
    _assert_units(figs)
    assert not any("px" in xl + yl for _, xl, yl in _axes_labels(figs))
    # the fitted drag coefficient is in the table with its uncertainty and unit
    row = soup.find_all("table")[0].find("tbody").find("tr").get_text()
    k = d.findings[0].params["k_xy"]
    assert k == pytest.approx(0.35, rel=0.03) and f"{k:.4g}" in row


def test_start_up_transient_is_marked_not_setting_the_scale(two_effect):
    """A 0.3 s start-up transient of 150 rad/s^2 added to the log's angular acceleration: the
    rotational panel keeps the scale of the rest (the 1st-99th percentile), and the transient
    is drawn as markers at the edge and counted."""
    _, d, _ = two_effect
    meas = dict(d.data.meas)
    alpha = meas["alpha_body"].copy()
    k = int(round(0.3 / float(np.median(d.data.sig.dt))))
    alpha[:k, 0] += 150.0
    meas["alpha_body"] = alpha
    d2 = replace(d, data=replace(d.data, meas=meas))
    fig = plots.plot_residuals(d2)
    ax = next(a for a in fig.axes if "rad/s²" in a.get_ylabel())
    lo, hi = ax.get_ylim()
    rest = plots.residual_channels(d2)["alpha_body"][k + d.data.window:]
    assert hi < 10.0 and hi > np.percentile(rest, 99)     # the transient does not set it
    marks = [ln for ln in ax.get_lines() if ln.get_marker() == "^"]
    assert marks and all(np.allclose(ln.get_ydata(), hi) for ln in marks)
    assert sum(len(ln.get_xdata()) for ln in marks) >= k
    assert any("beyond the axis" in t.get_text() for t in ax.texts)


def test_render_is_deterministic_and_written_atomically(no_image, tmp_path):
    d = no_image
    assert render_html(d, "x") == render_html(d, "x")      # figures drawn afresh, same bytes
    page = write_report(d, tmp_path, log_name="x")
    assert page == tmp_path / "index.html"
    assert [p.name for p in tmp_path.iterdir()] == ["index.html"]     # no temporary left


@pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's chromium is not installed")
def test_page_renders_in_headless_chromium_within_1280_px(two_effect, tmp_path):
    _, _, page = two_effect
    shot = tmp_path / "shot.png"
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--no-first-run", f"--user-data-dir={tmp_path / 'profile'}", "--hide-scrollbars",
           "--virtual-time-budget=20000", "--run-all-compositor-stages-before-draw",
           f"--screenshot={shot}", "--window-size=1280,2400", page.as_uri()]
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)
    im = np.asarray(Image.open(shot).convert("RGB")).astype(float)
    assert im.shape[1] == 1280
    grey = im.mean(axis=2)
    assert grey.std() > 20                                  # not blank
    assert np.mean(grey < 128) > 0.01                       # text and plot lines drawn
    # the content stays inside the centred 1040 px column: the margins right of it are the
    # page background throughout (nothing, not a table nor a figure, runs wider)
    # (headless Chromium sometimes leaves the viewport's last ~110 rows unpainted, white
    # across the page: judged above them)
    right = im[:2200, 1180:]
    assert np.ptp(right.reshape(-1, 3), axis=0).max() < 3, "content wider than the page"
    assert np.mean(grey[:150, 120:1160] < 100) > 0.002      # the title at the top
    shutil.rmtree(tmp_path / "profile", ignore_errors=True)


def test_error_fall_bars_and_notebook_display():
    """The three-measure bars (chapter 10) from an ErrorFall written here: bar heights are the
    numbers given, the floor is drawn, the y-axis has the channel's unit; every plotting
    function's figure shows itself in a notebook as a PNG (``_repr_png_``, no pyplot)."""
    from pinnvs.experiments.hidden import ErrorFall
    fall = ErrorFall("rotational", raw_before=0.4, raw_after=0.1, floor=0.08,
                     beyond_before=0.39, beyond_after=0.06, true_before=0.38, true_after=0.01)
    fig = plots.plot_error_fall(fall)
    ax = fig.axes[0]
    heights = sorted(round(p.get_height(), 6) for p in ax.patches)
    assert heights == sorted([0.4, 0.1, 0.39, 0.06, 0.38, 0.01])
    assert "[rad/s²]" in ax.get_ylabel()
    assert any(np.allclose(ln.get_ydata(), 0.08) for ln in ax.get_lines())
    png = Image.open(io.BytesIO(fig._repr_png_()))
    assert png.format == "PNG" and png.width == 640


def test_clean_flight_and_a_marker_never_in_view(tmp_path):
    """Nothing missing: no effect figure (absent, not empty), the page says so. The same log
    with the marker never in view (image columns present, all NaN): no image panels."""
    hf = hidden_flight(0, names=[], duration_s=10.0)
    d = diagnose(hf.log)
    assert not d.significant, d.table()
    soup = _check_page(write_report(d, tmp_path / "clean"), d)
    assert len(soup.find_all("figure")) == 3 and plots.plot_effects(d) is None
    assert "No effect of the catalog is significant" in soup.find(class_="verdict").get_text()
    df = hf.log.data.copy()
    df[list(IMAGE_COLUMNS)] = np.nan
    df["visible"] = 0
    d2 = diagnose(FlightLog(df, dict(hf.log.meta)))
    soup = _check_page(write_report(d2, tmp_path / "blind"), d2)
    figs = report_figures(d2)
    _assert_units(figs)
    assert not any("px" in xl + yl for _, xl, yl in _axes_labels(figs))
    assert "never in view" in soup.get_text()


#: pyulog's test logs: in the repository, or in the shared folder beside the checkout
ULOG_FIXTURES = next((p for p in (Path(__file__).resolve().parent / "fixtures" / "ulog",
                                  Path(__file__).resolve().parents[1] / "shared" / "fixtures"
                                  / "ulog",
                                  Path(__file__).resolve().parents[2] / "shared" / "fixtures"
                                  / "ulog") if p.is_dir()), Path("/work/shared/fixtures/ulog"))


def test_ulog_input_gets_the_page(tmp_path):
    """PX4 ULog input (pyulog's public test logs, not our simulator's). Both fixtures are on
    the ground: the command line writes a page that says so (the same style, nothing
    external, no figures). The page for a diagnosed ULog is the page of any log (the import
    makes a FlightLog first): forced through the diagnosis, the SITL fixture's log (125 Hz,
    no image columns) gets it, with units on every axis and no image panels."""
    pytest.importorskip("pinnvs.px4.ulog", reason="the ULog import is not in this build")
    ulg = ULOG_FIXTURES / "px4_sitl_tagged_groundtruth.ulg"
    if not ulg.exists():
        pytest.skip(f"no ULog fixture at {ulg}")
    out = tmp_path / "ground"
    assert main(["diagnose", str(ulg), "--report", str(out)]) == 0
    soup = BeautifulSoup((out / "index.html").read_text(encoding="utf-8"), "html.parser")
    assert not _external_loads(soup)
    assert "not airborne" in soup.find(class_="verdict").get_text()
    assert ulg.name in soup.find("h1").get_text() and not soup.find_all("figure")
    log = load_log(ulg)
    d = diagnose(log)
    soup = _check_page(write_report(d, tmp_path / "forced", log_name=ulg.name), d)
    figs = report_figures(d)
    _assert_units(figs)
    assert not any("px" in xl + yl for _, xl, yl in _axes_labels(figs))
    assert "no image columns" in soup.get_text()
