"""The report's figures, drawn with matplotlib (Agg) and returned as PNG bytes.

Each figure is a pure function of the report (and, for the BEV map, the run's outputs). The
BEV is drawn as seen from above with the ego vehicle driving up the page: the grid's x axis
(forward) is vertical, its y axis (left) runs right to left, so the trajectories' own axes
(x lateral right, y forward) are the plot's x and y.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.figure import Figure

from sad_deploy.report.model import CompileReport, CoreTable

Outputs = Mapping[str, torch.Tensor]
DPI = 90


def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def energy_figure(report: CompileReport, outputs: Outputs | None = None) -> bytes | None:
    """The four accountings side by side (log scale) and the profile's breakdown."""
    shown = [a for a in report.energy.accountings if a.total_mj is not None]
    if not shown:
        return None
    rows = [(a.title, a.total_mj) for a in shown]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 3.2), width_ratios=(3, 2))
    names, totals = zip(*rows, strict=True)
    ax.barh(range(len(rows)), totals, color="#4878a8")
    ax.set_yticks(range(len(rows)), names, fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("energy per plan [mJ]")
    ax.invert_yaxis()
    for i, (a, v) in enumerate(zip(shown, totals, strict=True)):
        ax.text(v, i, f" {'>= ' if a.lower_bound else ''}{v:.4g}", va="center", fontsize=8)
    prof = report.accounting("profile")
    if prof.total_mj is not None and prof.terms_mj:
        terms = list(prof.terms_mj.items())
        bx.bar([t for t, _ in terms], [v for _, v in terms], color="#d08030")
        bx.set_ylabel("mJ per plan")
        bound = " (lower bound: see excluded terms)" if prof.lower_bound else ""
        bx.set_title(f"profile {report.profile.name}: breakdown{bound}", fontsize=9)
    else:
        bx.axis("off")
        bx.text(0.5, 0.5, f"profile energy: {prof.status}", ha="center", wrap=True)
    return _png(fig)


def firing_figure(report: CompileReport, outputs: Outputs | None = None) -> bytes | None:
    """Firing rate of every spiking neuron node, in graph order."""
    rows = [(r.name, r.firing_rate) for r in report.layers if r.firing_rate is not None]
    if not rows:
        return None
    fig, ax = plt.subplots(figsize=(11, 3.2))
    rates = [v for _, v in rows]
    ax.bar(range(len(rows)), rates, width=1.0, color="#58a060")
    ax.set_xlabel(f"neuron node (graph order, {len(rows)} nodes)")
    ax.set_ylabel("spikes / neuron / step")
    ax.set_xlim(-0.5, len(rows) - 0.5)
    top = sorted(range(len(rows)), key=lambda i: -rates[i])[:3]
    for i in top:
        ax.annotate(rows[i][0], (i, rates[i]), fontsize=7, rotation=20)
    return _png(fig)


_CHIP_VIEW_ABOVE = 1024
"""Chips beyond which the mesh picture shows one pixel per chip: a tile-level picture of
thousands of chips is downsampled into noise (the official SAD on loihi2 uses 35,927)."""


@dataclass(frozen=True, slots=True)
class _MeshLayout:
    """Chips as blocks of tiles on a near-square grid, ``gap`` pixels between chips."""

    chips_x: int
    tiles_x: int
    tiles_y: int
    gap: int = 1

    def pixels(self, chip: np.ndarray, tx: np.ndarray, ty: np.ndarray) -> tuple[np.ndarray, ...]:
        """(rows, columns) of tiles in the picture."""
        cy, cx = np.divmod(chip, self.chips_x)
        return cy * (self.tiles_y + self.gap) + ty, cx * (self.tiles_x + self.gap) + tx

    def shape(self, n_chips: int) -> tuple[int, int]:
        """(rows, columns) of the picture."""
        rows = math.ceil(n_chips / self.chips_x) * (self.tiles_y + self.gap)
        return rows, self.chips_x * (self.tiles_x + self.gap)


def _mesh_image(
    layout: _MeshLayout, where: tuple[np.ndarray, ...], values: list[int], n_chips: int
) -> np.ndarray:
    """Per-pixel sums of ``values`` at (chip, tile x, tile y) ``where``; NaN where unused."""
    rows, width = layout.shape(n_chips)
    r, c = layout.pixels(*where)
    pixel = r * width + c
    sums = np.bincount(pixel, weights=np.asarray(values, dtype=np.float64), minlength=rows * width)
    used = np.bincount(pixel, minlength=rows * width) > 0
    return np.where(used, sums, np.nan).reshape(rows, width)


def _mesh_view(t: CoreTable, n_chips: int) -> tuple[_MeshLayout, tuple[np.ndarray, ...], str]:
    """Layout, per-core (chip, tile x, tile y) and the caption of the picture's pixels."""
    chip = np.asarray(t.chip, dtype=np.int64)
    side = math.ceil(math.sqrt(n_chips))
    if n_chips > _CHIP_VIEW_ABOVE:
        zero = np.zeros_like(chip)
        return _MeshLayout(side, 1, 1, gap=0), (chip, zero, zero), "each pixel one chip"
    tx, ty = np.asarray(t.tile_x, dtype=np.int64), np.asarray(t.tile_y, dtype=np.int64)
    layout = _MeshLayout(side, int(tx.max()) + 1, int(ty.max()) + 1)
    return layout, (chip, tx, ty), "each block is one chip, each pixel one tile"


def mesh_figure(report: CompileReport, outputs: Outputs | None = None) -> bytes | None:
    """Used tiles of every chip: neurons per tile, and packets sent when counted."""
    t = report.placement.cores
    if not t.core:
        return None
    n_chips = max(t.chip) + 1
    layout, where, caption = _mesh_view(t, n_chips)
    series = [("neurons", t.neurons, "viridis")]
    if t.packets is not None:
        series.append(("spike packets sent", t.packets, "magma"))
    fig, axes = plt.subplots(1, len(series), figsize=(6 * len(series), 5), squeeze=False)
    crit = report.latency.critical_core
    for ax, (title, values, cmap) in zip(axes[0], series, strict=True):
        im = ax.imshow(_mesh_image(layout, where, values, n_chips), cmap=cmap,
                       interpolation="nearest")  # fmt: skip
        fig.colorbar(im, ax=ax, shrink=0.8)
        ax.set_title(f"{title} per {'chip' if layout.gap == 0 else 'tile'}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        if crit is not None and crit in t.core:
            i = t.core.index(crit)
            r, c = layout.pixels(*(np.asarray([w[i]]) for w in where))
            ax.plot(int(c[0]), int(r[0]), "r*", ms=12, label=f"critical core {crit}")
            ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(
        f"{report.placement.cores_used} cores on {report.placement.chips_used} chips "
        f"({report.profile.name}); {caption}",
        fontsize=10,
    )
    return _png(fig)


def _bev(image: np.ndarray) -> np.ndarray:
    """(X forward, Y left) grid -> image rows (forward, top first), cols (right, left first)."""
    return image[::-1, ::-1]


def bev_figure(report: CompileReport, outputs: Outputs | None = None) -> bytes | None:
    """HD map and vehicle segmentation of the present frame, with the three trajectories."""
    if outputs is None or "hdmap" not in outputs or len(report.plan.bev_bounds) != 2:
        return None
    (x0, x1, _), (y0, y1, _) = report.plan.bev_bounds
    extent = (-y1, -y0, x0, x1)
    hd = outputs["hdmap"][0].float()
    lane = hd[0:2].argmax(0).numpy()
    drivable = hd[2:4].argmax(0).numpy() if hd.shape[0] >= 4 else np.zeros_like(lane)
    panels: list[tuple[str, np.ndarray]] = [("drivable area + lane dividers", drivable + 2 * lane)]
    seg = outputs.get("segmentation")
    if seg is not None:
        present = seg.shape[1] - 1 - (len(report.plan.final_traj) or 0)
        present = min(max(present, 0), seg.shape[1] - 1)
        panels.append(("vehicles (present frame)", seg[0, present].argmax(0).numpy()))
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 5), squeeze=False)
    for ax, (title, img) in zip(axes[0], panels, strict=True):
        ax.imshow(_bev(img), extent=extent, cmap="Greys", vmin=0, vmax=3, interpolation="nearest")
        _trajectories(ax, report)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("lateral [m] (right +)")
        ax.set_ylabel("forward [m]")
    axes[0][0].legend(fontsize=7, loc="lower left")
    return _png(fig)


def _trajectories(ax: plt.Axes, report: CompileReport) -> None:
    plan = report.plan
    styles = (
        (plan.gt_traj, "expert", "#2ca02c", "--"),
        (plan.selected_traj, "chosen (cost argmin)", "#ff7f0e", "-"),
        (plan.final_traj, "refined (GRU)", "#d62728", "-"),
    )
    for traj, label, color, ls in styles:
        if traj:
            pts = np.array([[0.0, 0.0]] + [p[:2] for p in traj])
            ax.plot(pts[:, 0], pts[:, 1], ls, color=color, lw=2, marker="o", ms=3, label=label)
    ax.plot(0, 0, "b^", ms=6, zorder=1)


def latency_figure(report: CompileReport, outputs: Outputs | None = None) -> bytes | None:
    """Length of each global time step."""
    steps = report.latency.per_step_s
    if not steps:
        return None
    fig, ax = plt.subplots(figsize=(11, 2.8))
    ax.bar(range(len(steps)), [s * 1e6 for s in steps], color="#8060a8")
    ax.set_xlabel("global time step")
    ax.set_ylabel("step length [us]")
    return _png(fig)


FIGURES: Mapping[str, tuple[str, Callable[[CompileReport, Outputs | None], bytes | None]]] = (
    MappingProxyType(
        {
            "energy": ("Energy per plan: four accountings", energy_figure),
            "latency": ("Latency per time step", latency_figure),
            "mesh": ("Cores on the mesh: load and traffic", mesh_figure),
            "firing": ("Firing rates per neuron layer", firing_figure),
            "bev": ("BEV outputs and trajectories", bev_figure),
        }
    )
)
"""Figure key -> (caption, drawing function); a function returns None when it has no data."""


def render_figures(report: CompileReport, outputs: Outputs | None) -> dict[str, bytes]:
    """Every figure that has data, as PNG bytes, in `FIGURES` order."""
    out = {}
    for key, (_, fn) in FIGURES.items():
        png = fn(report, outputs)
        if png is not None:
            out[key] = png
    return out
