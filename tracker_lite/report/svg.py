"""Hand-written SVG charts (no matplotlib): stacked panels of polylines with ticks and a caption."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from html import escape

import numpy as np

COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#7f7f7f")
MEASURED_LABEL = "measured (what the controller sees)"   # the sensor's angle, noise and latency included
TRUE_LABEL = "true (simulator only)"                     # the simulated joint's angle; a rig has none


@dataclass
class Series:
    label: str
    x: np.ndarray
    y: np.ndarray
    colour: str | None = None
    dash: str | None = None           # e.g. "4 3" for a dashed line


@dataclass
class Panel:
    title: str
    ylabel: str
    series: list[Series] = field(default_factory=list)


def nice_ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    """Round tick values covering [lo, hi] (1, 2, 5 x 10^k spacing)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return [0.0]
    if hi <= lo:
        hi = lo + 1.0
    raw = (hi - lo) / max(count, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(s * mag for s in (1, 2, 5, 10) if s * mag >= raw)
    start = math.ceil(lo / step - 1e-9) * step
    ticks, v = [], start
    while v <= hi + 1e-9 * step:
        ticks.append(round(v, 10))
        v += step
    return ticks


def _range(panel: Panel) -> tuple[float, float, float, float]:
    xs = [s.x[np.isfinite(s.y)] for s in panel.series]
    ys = [s.y[np.isfinite(s.y)] for s in panel.series]
    xs = np.concatenate(xs) if xs else np.zeros(1)
    ys = np.concatenate(ys) if ys else np.zeros(1)
    if xs.size == 0:
        xs = np.zeros(1)
    if ys.size == 0:
        ys = np.zeros(1)
    x0, x1 = float(xs.min()), float(xs.max())
    y0, y1 = float(ys.min()), float(ys.max())
    pad = 0.05 * (y1 - y0) if y1 > y0 else 1.0
    return x0, (x1 if x1 > x0 else x0 + 1.0), y0 - pad, y1 + pad


def _polyline(s: Series, sx, sy, colour: str) -> str:
    """One polyline per finite run of the series (NaN breaks the line)."""
    out = []
    ok = np.isfinite(s.y) & np.isfinite(s.x)
    runs, cur = [], []
    for i in range(len(s.y)):
        if ok[i]:
            cur.append(f"{sx(s.x[i]):.1f},{sy(s.y[i]):.1f}")
        elif cur:
            runs.append(cur)
            cur = []
    if cur:
        runs.append(cur)
    dash = f' stroke-dasharray="{s.dash}"' if s.dash else ""
    for pts in runs:
        out.append(f'<polyline fill="none" stroke="{colour}" stroke-width="1.5"{dash} points="{" ".join(pts)}"/>')
    return "\n".join(out)


def render(panels: list[Panel], title: str, caption: str = "", xlabel: str = "time [s]",
           width: int = 900, panel_height: int = 220) -> str:
    """An SVG document: `panels` stacked vertically sharing the x label, with a title and caption."""
    left, right, top, gap, bottom = 70, 280, 40, 45, 60      # right: room for the legend's labels
    height = top + len(panels) * (panel_height + gap) + bottom
    w_plot = width - left - right
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width} {height}" width="{width}" '
             f'height="{height}" font-family="sans-serif" font-size="12">',
             f'<rect width="{width}" height="{height}" fill="white"/>',
             f'<text x="{width / 2}" y="22" text-anchor="middle" font-size="15">{escape(title)}</text>']
    for k, panel in enumerate(panels):
        y_top = top + k * (panel_height + gap) + 10
        x0, x1, y0, y1 = _range(panel)
        sx = lambda x, x0=x0, x1=x1: left + (x - x0) / (x1 - x0) * w_plot          # noqa: E731
        sy = lambda y, y0=y0, y1=y1, yt=y_top: yt + (1 - (y - y0) / (y1 - y0)) * panel_height  # noqa: E731
        parts.append(f'<rect x="{left}" y="{y_top}" width="{w_plot}" height="{panel_height}" fill="none" stroke="#444"/>')
        parts.append(f'<text x="{left}" y="{y_top - 5}" font-size="13">{escape(panel.title)}</text>')
        parts.append(f'<text transform="translate(18,{y_top + panel_height / 2}) rotate(-90)" '
                     f'text-anchor="middle">{escape(panel.ylabel)}</text>')
        for v in nice_ticks(y0, y1):
            y = sy(v)
            parts.append(f'<line x1="{left}" x2="{left + w_plot}" y1="{y:.1f}" y2="{y:.1f}" stroke="#ddd"/>')
            parts.append(f'<text x="{left - 6}" y="{y + 4:.1f}" text-anchor="end">{v:g}</text>')
        for v in nice_ticks(x0, x1, 8):
            x = sx(v)
            parts.append(f'<text x="{x:.1f}" y="{y_top + panel_height + 15}" text-anchor="middle">{v:g}</text>')
        for i, s in enumerate(panel.series):
            colour = s.colour or COLOURS[i % len(COLOURS)]
            parts.append(_polyline(s, sx, sy, colour))
            ly = y_top + 14 + 16 * i
            parts.append(f'<line x1="{left + w_plot + 10}" x2="{left + w_plot + 30}" y1="{ly - 4}" y2="{ly - 4}" '
                         f'stroke="{colour}" stroke-width="2"' + (f' stroke-dasharray="{s.dash}"' if s.dash else "") + "/>")
            parts.append(f'<text x="{left + w_plot + 35}" y="{ly}">{escape(s.label)}</text>')
    parts.append(f'<text x="{left + w_plot / 2}" y="{height - bottom + 10}" text-anchor="middle">{escape(xlabel)}</text>')
    if caption:
        parts.append(f'<text x="{left}" y="{height - 18}" font-size="13">{escape(caption)}</text>')
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def episode_figure(log, title: str | None = None) -> str:
    """Target vs measured (and true) angle, the error, and the pressures of one EpisodeLog."""
    t = log.t_s
    n, m = log.angle_deg.shape[1], log.pressure_kpa.shape[1]
    ang = Panel("joint angle", "angle [deg]")
    err = Panel("tracking error (measured - target)", "error [deg]")
    for j in range(n):
        suffix = f" {j}" if n > 1 else ""
        ang.series.append(Series("target" + suffix, t, log.target_deg[:, j], "#1f77b4", "5 3"))
        if np.isfinite(log.true_angle_deg[:, j]).any():   # drawn before the measured line, which stays on top
            ang.series.append(Series(TRUE_LABEL + suffix, t, log.true_angle_deg[:, j], "#7f7f7f"))
        ang.series.append(Series(MEASURED_LABEL + suffix, t, log.angle_deg[:, j], "#d62728"))
        err.series.append(Series("error" + suffix, t, log.angle_deg[:, j] - log.target_deg[:, j], "#d62728"))
    prs = Panel("muscle pressure", "pressure [kPa]")
    names = ["flexor", "extensor"] if m == 2 else [f"muscle {i}" for i in range(m)]
    for i in range(m):
        prs.series.append(Series(f"{names[i]} measured", t, log.pressure_kpa[:, i], COLOURS[2 + 2 * i % 4]))
        prs.series.append(Series(f"{names[i]} command", t, log.command_kpa[:, i], COLOURS[2 + 2 * i % 4], "3 2"))
    caption = (f"MSE {log.mse:.1f} deg^2   RMSE {log.rmse:.2f} deg   max |error| {log.max_error:.2f} deg   "
               f"({log.n_steps} steps)")
    return render([ang, err, prs], title or log.name, caption)
