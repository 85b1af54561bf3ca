"""Report figures with matplotlib's object API (Agg canvases, no pyplot and so no global figure
state): the wear trend with its interval band, thresholds and projection; the TSA order spectrum
with the mesh harmonics and the twin's expectation; the TSA waveform. As inline SVG for HTML, and
as pages of a PDF (with a summary page) through matplotlib's PDF backend."""

from __future__ import annotations

import io
import re
from datetime import datetime, timedelta
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure

STATE_COLOURS = ("#1b7837", "#b8860b", "#d95f02", "#b2182b")
INK = "#1a1a1a"


def _figure(width: float = 8.0, height: float = 3.6) -> Figure:
    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def wear_trend(points: list[dict[str, Any]], thresholds_um: list[float], limit_um: float,
               rate: dict[str, Any] | None, title: str, inspections: list[dict[str, Any]] | None = None) -> Figure:
    fig = _figure()
    ax = fig.add_subplot()
    inspections = inspections or []
    if inspections:
        ti = [datetime.fromisoformat(p["t"]) for p in inspections]
        d = np.array([p["depth_um"] for p in inspections])
        ax.errorbar(ti, d, yerr=1.96 * np.array([p["uncertainty_um"] for p in inspections]), fmt="D", color="#b35806",
                    markersize=5, capsize=3, label="inspection (95 % error bar)")
    if points:
        t = [datetime.fromisoformat(p["t"]) for p in points]
        v = np.array([p["value"] for p in points])
        lo = np.array([p["lo"] for p in points])
        hi = np.array([p["hi"] for p in points])
        ax.fill_between(t, lo, hi, color="#4575b4", alpha=0.25, linewidth=0, label="95 % interval")
        ax.plot(t, v, color="#08306b", marker="o", markersize=3, linewidth=1.5, label="wear depth estimate")
        if rate and rate.get("calendar_hours_to_limit"):
            t_end = t[-1] + timedelta(hours=rate["calendar_hours_to_limit"])
            ax.plot([t[-1], t_end], [rate["current_depth_um"], limit_um], color="#08306b", linestyle="--",
                    linewidth=1, label="projection to the limit")
        top = max(float(np.nanmax(hi)), limit_um, *[p["hi"] for p in inspections]) * 1.08
    elif inspections:
        top = max(limit_um, *[p["hi"] for p in inspections]) * 1.08
    else:
        ax.text(0.5, 0.5, "no wear estimates in the period", transform=ax.transAxes, ha="center", va="center")
        top = limit_um * 1.08
    for (name, y), colour in zip(zip(("mild", "moderate", "severe"), thresholds_um), STATE_COLOURS[1:]):
        ax.axhline(y, color=colour, linewidth=1, linestyle=":")
        ax.annotate(name, (1.0, y), xycoords=("axes fraction", "data"), xytext=(-4, 2), textcoords="offset points",
                    ha="right", color=colour, fontsize=8)
    ax.axhline(limit_um, color="#67001f", linewidth=1.2, label=f"wear limit {limit_um:g} µm")
    ax.set_ylim(0, top)
    ax.set_ylabel("maximum wear depth, µm")
    ax.set_title(title, fontsize=10, loc="left")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    fig.autofmt_xdate()
    return fig


def order_spectrum(plot: dict[str, Any], expected_sensor: list[float] | None, title: str) -> Figure:
    """The TSA order spectrum, the mesh harmonics marked, the twin's expected amplitude beside each."""
    fig = _figure()
    ax = fig.add_subplot()
    orders = np.asarray(plot["order_spectrum"]["order"])
    amp = np.asarray(plot["order_spectrum"]["amplitude"])
    ax.vlines(orders, 0, amp, color="#4d4d4d", linewidth=0.8)
    teeth = plot["teeth"]
    for k, o in enumerate(plot["order_spectrum"]["mesh_orders"], start=1):
        ax.plot([o], [amp[o]], "o", color="#b2182b", markersize=5, label="measured mesh harmonic" if k == 1 else None)
        ax.annotate(f"{k}×", (o, amp[o]), xytext=(0, 5), textcoords="offset points", ha="center", fontsize=8)
        if expected_sensor is not None and k <= len(expected_sensor):
            ax.plot([o + 0.35 * teeth / 10], [expected_sensor[k - 1]], "D", color="#2166ac", markersize=5,
                    markerfacecolor="none", label="twin expectation" if k == 1 else None)
    ax.set_xlabel(f"order of the shaft (mesh at order {teeth})")
    ax.set_ylabel("amplitude, m/s²")
    ax.set_title(title, fontsize=10, loc="left")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    return fig


def tsa_waveform(plot: dict[str, Any], title: str) -> Figure:
    fig = _figure(height=3.0)
    ax = fig.add_subplot()
    angle = np.degrees(np.asarray(plot["tsa"]["angle_rad"]))
    ax.plot(angle, plot["tsa"]["amplitude"], color="#08306b", linewidth=0.8)
    ax.set_xlim(0, 360)
    ax.set_xlabel("shaft angle, degrees")
    ax.set_ylabel("TSA, m/s²")
    ax.set_title(title, fontsize=10, loc="left")
    ax.grid(alpha=0.3)
    return fig


def summary_page(lines: list[tuple[str, str]], title: str) -> Figure:
    """A text page (A4 portrait) for the PDF: a title and label/value rows."""
    fig = Figure(figsize=(8.27, 11.69), dpi=100)
    FigureCanvasAgg(fig)
    fig.text(0.08, 0.95, title, fontsize=16, weight="bold", va="top", color=INK)
    y = 0.9
    for label, value in lines:
        if label == "":
            y -= 0.012
            continue
        fig.text(0.08, y, label, fontsize=10, va="top", weight="bold" if value == "" else "normal", color=INK)
        fig.text(0.42, y, value, fontsize=10, va="top", color=INK, wrap=True)
        y -= 0.024
        if y < 0.05:
            break
    return fig


def svg(fig: Figure, label: str) -> str:
    """The figure as inline SVG with an accessible name (the XML prolog, the RDF metadata and the
    fixed size removed), styled by presentation attributes only (see :func:`without_inline_style`);
    its size comes from the page's ``svg.chart`` rule."""
    buf = io.StringIO()
    fig.savefig(buf, format="svg", metadata={"Date": None})
    text = buf.getvalue()
    text = text[text.index("<svg"):]
    text = re.sub(r"<metadata>.*?</metadata>\s*", "", text, count=1, flags=re.S)
    text = re.sub(r'<svg([^>]*?) width="[^"]*" height="[^"]*"', r'<svg\1', text, count=1)
    return without_inline_style(text.replace("<svg", f'<svg role="img" aria-label="{label}" class="chart"', 1))


#: matplotlib's one style sheet of an SVG, first in its ``<defs>``:
#: ``*{stroke-linejoin: round; stroke-linecap: butt}``
_SVG_STYLE_SHEET = re.compile(r"(<svg\b[^>]*?)(>\s*<defs>)\s*<style[^>]*>\s*\*\s*\{([^}]*)\}\s*</style>")
_STYLE_ATTRIBUTE = re.compile(r' style="([^"]*)"')


def _attributes(declarations: str) -> str:
    pairs = (d.split(":", 1) for d in declarations.split(";") if ":" in d)
    return "".join(f' {name.strip()}="{value.strip()}"' for name, value in pairs)


def without_inline_style(html: str) -> str:
    """``html`` with matplotlib's SVG styling as presentation attributes, so a page can forbid
    inline style (Content-Security-Policy ``style-src 'self'``): each ``style="..."`` becomes the
    attributes of the same names (matplotlib writes only SVG presentation properties there), and
    each SVG's style sheet, which sets two inherited properties on every element, becomes
    attributes of its ``<svg>`` element. Also applied to stored reports made before."""
    html = _SVG_STYLE_SHEET.sub(lambda m: m.group(1) + _attributes(m.group(3)) + m.group(2), html)
    return _STYLE_ATTRIBUTE.sub(lambda m: _attributes(m.group(1)), html)


def pdf(pages: list[Figure], title: str) -> bytes:
    buf = io.BytesIO()
    with PdfPages(buf, metadata={"Title": title, "Creator": "gearwatch", "CreationDate": None}) as doc:
        for fig in pages:
            doc.savefig(fig)
    return buf.getvalue()
