"""The score stage's figures: per-weather bars and the qualitative camera/radar panel.

matplotlib (Agg) and PIL are imported inside the functions: importing this module is cheap.
"""
from __future__ import annotations

import os
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import sectors

GT_COLOUR, PRED_COLOUR = "yellow", "cyan"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=110, bbox_inches="tight", metadata={"Software": None})
    os.replace(tmp, path)


def weather_bars(model: dict[str, dict], prior: dict[str, dict], path: Path,
                 ci: dict[str, dict] | None = None, label: str = "model") -> None:
    """Per-weather F1 and hallucination bars, model vs prior (model bars carry CIs)."""
    plt = _pyplot()
    weathers = list(model)
    x = np.arange(len(weathers))
    fig, axes = plt.subplots(1, 2, figsize=(max(6.0, 1.6 * len(weathers) + 3), 3.6))
    for ax, metric, title in ((axes[0], "f1", "Class F1 (higher is better)"),
                              (axes[1], "hallucination", "Hallucination (lower is better)")):
        vals = [_num(model[w].get(metric)) for w in weathers]
        pvals = [_num(prior.get(w, {}).get(metric)) for w in weathers]
        err = np.array([_err((ci or {}).get(w, {}).get(metric), v)
                        for w, v in zip(weathers, vals)]).T.reshape(2, -1)
        bars = ax.bar(x - 0.2, vals, 0.4, yerr=err, capsize=3, label=label, color="#1f77b4")
        pbars = ax.bar(x + 0.2, pvals, 0.4, label="prior baseline", color="#bbbbbb",
                       edgecolor="#666666", hatch="//")
        for b in (bars, pbars):
            ax.bar_label(b, fmt="%.2f", fontsize=7, padding=2)
        for offset, series in ((-0.2, vals), (0.2, pvals)):  # undefined (e.g. no predictions)
            for xi, v in zip(x, series):
                if np.isnan(v):
                    ax.text(xi + offset, 0.02, "n/a", ha="center", fontsize=7)
        ax.set_xticks(x, [w.replace("_", " ") for w in weathers])
        ax.set_xlim(-0.6, len(weathers) - 0.4)  # undefined (NaN) bars do not autoscale
        ax.set_ylim(0, 1.15)
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=8, frameon=False)
    fig.suptitle("Caption-as-detection per weather (error bars: bootstrap CI)", fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    _save(fig, path)
    plt.close(fig)


def variant_weather_bars(variants: dict[str, dict[str, dict]],
                         priors: dict[str, dict[str, dict]], path: Path,
                         cis: dict[str, dict[str, dict]] | None = None,
                         n_sequences: dict[str, int] | None = None) -> None:
    """Table I's per-weather chart (the paper's weather figure): grouped F1 and hallucination
    bars, one bar per configuration (colours) and per prior baseline (hatched greys), one group
    per weather; `cis[name][weather][metric]` = [lo, hi] draws error bars (sequence-level
    bootstrap), `n_sequences` labels each weather with its number of sequences."""
    plt = _pyplot()
    colours = plt.get_cmap("tab10").colors
    greys = ("#bbbbbb", "#e0e0e0", "#888888")
    cis = cis or {}
    series = [(name, pw, {"color": colours[i % len(colours)]})
              for i, (name, pw) in enumerate(variants.items())] + \
             [(name, pw, {"color": greys[i % len(greys)], "edgecolor": "#555555", "hatch": "//"})
              for i, (name, pw) in enumerate(priors.items())]
    weathers = list(dict.fromkeys(w for _, pw, _ in series for w in pw))
    x = np.arange(len(weathers))
    width = 0.8 / max(len(series), 1)
    fig, axes = plt.subplots(2, 1, sharex=True,
                             figsize=(max(7.0, 0.3 * len(weathers) * len(series) + 2), 6.8))
    for ax, metric, title in ((axes[0], "f1", "Class F1 (higher is better)"),
                              (axes[1], "hallucination", "Hallucination (lower is better)")):
        for j, (name, pw, style) in enumerate(series):
            vals = [_num(pw.get(w, {}).get(metric)) for w in weathers]
            err = np.array([_err(cis.get(name, {}).get(w, {}).get(metric), v)
                            for w, v in zip(weathers, vals)]).T.reshape(2, len(weathers))
            offset = (j - (len(series) - 1) / 2) * width
            ax.bar(x + offset, np.nan_to_num(vals), width, label=name, yerr=err,
                   error_kw={"elinewidth": 0.7, "capsize": 1.5, "ecolor": "#333333"}, **style)
        ax.set_ylim(0, 1.1)
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    n_sequences = n_sequences or {}
    axes[1].set_xticks(x, [w.replace("_", " ") + (f"\n({n_sequences[w]} seq.)"
                                                  if w in n_sequences else "")
                           for w in weathers])
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(series), 5), fontsize=8,
               frameon=False)
    fig.suptitle("Per weather across configurations (error bars: 95 % CI, sequences resampled)",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0.09, 1, 1))
    _save(fig, path)
    plt.close(fig)


def _num(v) -> float:
    return np.nan if v is None else float(v)


def _err(interval, v: float) -> tuple[float, float]:
    """Error-bar lengths below/above v from a [lo, hi] interval (0 where unknown)."""
    if not interval or None in interval or np.isnan(v):
        return 0.0, 0.0
    return max(v - interval[0], 0.0), max(interval[1] - v, 0.0)


@dataclass
class Panel:
    """One qualitative row: a frame's camera image, radar heatmap and objects."""
    title: str
    camera: Path | None
    heatmap: np.ndarray | None          # (range, azimuth), dB
    range_m: np.ndarray | None = None
    azimuth_deg: np.ndarray | None = None
    gt: list[tuple[float, float]] = field(default_factory=list)    # (azimuth°, range m)
    pred: list[tuple[float, float]] = field(default_factory=list)
    gt_text: str = ""       # parsed summaries, one object per line
    pred_text: str = ""
    raw_text: str = ""      # the generated caption as the model wrote it


def _camera_left_half(path: Path | None):
    if path is None or not Path(path).is_file():
        return None
    from PIL import Image

    with Image.open(path) as im:
        im = im.convert("RGB")
        return np.asarray(im.crop((0, 0, im.width // 2, im.height)))


def qualitative(panels: list[Panel], path: Path, fov_deg: float = sectors.FOV_DEG,
                max_range_m: float = 80.0) -> None:
    plt = _pyplot()
    from matplotlib import patheffects

    # A dark outline keeps the yellow/cyan markers visible on bright returns.
    outline = [patheffects.withStroke(linewidth=4, foreground="black")]
    n = max(len(panels), 1)
    fig, axes = plt.subplots(n, 3, figsize=(13, 3.3 * n), squeeze=False,
                             gridspec_kw={"width_ratios": [1.3, 1.0, 1.1]})
    for row, p in zip(axes, panels):
        cam, rad, txt = row
        img = _camera_left_half(p.camera)
        if img is None:
            cam.text(0.5, 0.5, "no camera image", ha="center", va="center")
        else:
            cam.imshow(img)
        cam.set_axis_off()
        cam.set_title(f"{p.title} — camera (front, left half)", fontsize=9)
        if p.heatmap is None:
            rad.text(0.5, 0.5, "no radar heatmap", ha="center", va="center")
            rad.set_axis_off()
        else:
            mesh = rad.pcolormesh(p.azimuth_deg, p.range_m, p.heatmap, shading="nearest",
                                  cmap="gray")
            fig.colorbar(mesh, ax=rad, fraction=0.046, pad=0.02, label="dB")
            lim = max(float(np.max(np.abs(p.azimuth_deg))), fov_deg)
            rad.set_xlim(lim, -lim)  # positive azimuth (left) drawn on the left
            rad.set_ylim(float(np.min(p.range_m)), float(np.max(p.range_m)))
            for edge in (fov_deg, -fov_deg):  # the caption FOV
                rad.axvline(edge, color="orange", lw=0.8, ls="--")
            rad.axhline(max_range_m, color="orange", lw=0.8, ls="--")
        # GT as open circles, predictions as crosses: a correct prediction sits inside its GT.
        if p.gt:
            az, r = zip(*p.gt)
            rad.scatter(az, r, marker="o", s=140, facecolors="none", edgecolors=GT_COLOUR,
                        linewidths=2, label="GT", path_effects=outline)
        if p.pred:
            az, r = zip(*p.pred)
            rad.scatter(az, r, marker="x", s=70, c=PRED_COLOUR, linewidths=2,
                        label="prediction", path_effects=outline)
        rad.set_xlabel("azimuth (deg, + = left)", fontsize=8)
        rad.set_ylabel("range (m)", fontsize=8)
        rad.set_title("radar range–azimuth (○ GT yellow, × prediction cyan; FOV dashed)",
                      fontsize=9)
        txt.set_axis_off()
        body = (f"GT:\n{p.gt_text}\n\nPrediction:\n{p.pred_text}\n\n"
                f"Raw output:\n{textwrap.fill(p.raw_text[:300] or '(empty)', 46)}")
        txt.text(0.0, 1.0, body, va="top", ha="left", fontsize=8, family="monospace",
                 transform=txt.transAxes)
    if not panels:
        axes[0][1].text(0.5, 0.5, "no frames", ha="center")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
