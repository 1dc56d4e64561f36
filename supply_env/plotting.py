"""Drawing a coverage configuration, as in the paper's Figs. 1 and 3.

`draw_configuration` draws one configuration on a matplotlib ``Axes``: the density (summed
over the demands) as a heat map on a logarithmic colour scale, every partition's Voronoi
boundaries, the robots with their supplies, the demands with theirs, and each cell's
centroid. `ConfigurationRenderer` turns that into environment frames (off-screen Agg for
``rgb_array``, a pyplot window for ``human``).

matplotlib is imported here only; nothing else in the package needs it.
"""

from __future__ import annotations

from typing import Any

import matplotlib
import numpy as np
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

from supply_env import density
from supply_env.coverage import Coverage, evaluate
from supply_env.scenario import Scenario

__all__ = [
    "draw_configuration",
    "total_density",
    "ConfigurationRenderer",
    "PARTITION_COLOURS",
    "require_interactive_backend",
]

#: Line / marker colour of partition j is ``PARTITION_COLOURS[j % len]``; chosen to stand out
#: on the viridis heat map.
PARTITION_COLOURS = ("white", "tab:red", "tab:orange", "magenta", "cyan", "tab:pink", "yellow", "tab:brown")


def total_density(scenario: Scenario, positions: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``sum_j phi_j`` (eqs. 6-8) at the (P, 2) ``points``; partitions without robots add 0.

    Summed in log space (`supply_env.density`), so kernels that underflow on a large arena
    do not turn into 0/0.
    """
    points = np.asarray(points, dtype=np.float64)
    positions = np.asarray(positions, dtype=np.float64)
    xmin, ymin, xmax, ymax = scenario.bounds
    origin = np.array([(xmin + xmax) / 2.0, (ymin + ymax) / 2.0])
    weights, totals, member = scenario.kernel_weights, scenario.total_demand, scenario.membership
    logs = []
    for j in range(scenario.num_demands):
        if totals[j] <= 0 or not member[j].any():
            continue
        base, kernels = density.affine_terms(
            scenario.precision,
            scenario.demand_locations[j] - origin,
            float(totals[j]),
            positions[member[j]] - origin,
            weights[j, member[j]],
        )
        logs.append(density.log_density(points - origin, base, kernels))
    if not logs:
        return np.zeros(len(points))
    logs = np.array(logs)
    top = logs.max(axis=0)
    return np.exp(top) * np.exp(logs - top).sum(axis=0)


def _density_image(scenario: Scenario, positions: np.ndarray, resolution: int) -> tuple[np.ndarray, float]:
    """Heat-map pixels (ny, nx) of the total density (NaN outside the region) and their max."""
    xmin, ymin, xmax, ymax = scenario.bounds
    width, height = xmax - xmin, ymax - ymin
    step = max(width, height) / resolution
    nx, ny = max(2, int(round(width / step))), max(2, int(round(height / step)))
    xs = xmin + (np.arange(nx) + 0.5) * width / nx  # pixel centres
    ys = ymin + (np.arange(ny) + 0.5) * height / ny
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    values = total_density(scenario, positions, grid)
    values = np.where(scenario.contains(grid), values, np.nan).reshape(ny, nx)
    top = float(np.nanmax(values)) if np.any(values > 0) else 1.0
    return values, top


def _cell_rings(coverage: Coverage) -> list[list[np.ndarray]]:
    """Closed outlines of every cell, per partition."""
    return [[np.vstack([c, c[:1]]) for c in cells if c is not None] for cells in coverage.cells]


def _centroid_segments(coverage: Coverage, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Member cells' (partition index (C,), robot -> centroid segments (C, 2, 2))."""
    js, idx = np.nonzero(coverage.member)
    return js, np.stack([positions[idx], coverage.centroid[js, idx]], axis=1)


def _label_side(x: float, xmin: float, xmax: float) -> tuple[float, str]:
    """Labels go to the right of a marker (as in the paper) unless it is near the right edge."""
    right = x < xmax - 0.22 * (xmax - xmin)
    return (1.0 if right else -1.0), ("left" if right else "right")


def _quantities(values: np.ndarray) -> str:
    """``[75, 0]`` as the paper prints them; one decimal only below 10 (``[13, 4.5]``)."""
    return "[" + ", ".join(f"{v:.0f}" if v >= 10 or v == round(v) else f"{v:.1f}" for v in values) + "]"


def draw_configuration(
    ax,
    scenario: Scenario,
    positions: np.ndarray,
    coverage: Coverage | None = None,
    *,
    show_density: bool = True,
    density_resolution: int = 150,
    density_decades: float = 6.0,
    show_cells: bool = True,
    show_centroids: bool = True,
    show_labels: bool = True,
    colorbar: bool | Any = False,
    title: str | None = None,
    tau: float | None = None,
) -> dict[str, Any]:
    """Draw one configuration on ``ax``, recognisably the paper's Figs. 1 and 3.

    - heat map of the total density ``sum_j phi_j`` on a log colour scale (viridis), spanning
      ``density_decades`` decades below its maximum (lower values get the lowest colour);
    - Voronoi boundaries of each partition j in ``PARTITION_COLOURS[j]``;
    - robots as white discs, their supplies ``[s_i^1, ...]`` printed to the right;
    - demands as crosses in their partition's colour, demands ``[d_j^1, ...]`` to the right;
    - each cell's centroid as a small dot in the partition's colour, joined to its robot.

    Args:
        ax: a matplotlib ``Axes``.
        scenario: the problem (region, demands, supplies).
        positions: (N, 2) robot positions to draw.
        coverage: the `Coverage` at ``positions`` (cells and centroids); None evaluates it
            (with ``tau``) when cells or centroids are shown.
        show_density, show_cells, show_centroids, show_labels: switch layers off.
        density_resolution: heat-map pixels along the longer side of the region.
        density_decades: colour range of the log scale, in decades below the maximum.
        colorbar: False, True (a colour bar beside ``ax``), or an ``Axes`` to draw it in.
        title: axes title.
        tau: quadrature accuracy if ``coverage`` must be evaluated.

    Returns:
        The artists by name: ``"density"`` (AxesImage or None), ``"cells"`` (list of
        LineCollection, one per partition), ``"robots"``, ``"demands"``, ``"centroids"``
        (PathCollections or None), ``"centroid_lines"`` (LineCollection or None),
        ``"robot_labels"``, ``"demand_labels"`` (lists of Text) and ``"colorbar"``.
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.shape != (scenario.num_robots, 2):
        raise ValueError(f"positions must have shape ({scenario.num_robots}, 2), got {positions.shape}")
    if coverage is None and (show_cells or show_centroids):
        coverage = evaluate(scenario, positions, tau=tau)
    xmin, ymin, xmax, ymax = scenario.bounds
    width, height = xmax - xmin, ymax - ymin
    artists: dict[str, Any] = {
        "density": None,
        "cells": [],
        "robots": None,
        "demands": None,
        "centroids": None,
        "centroid_lines": None,
        "robot_labels": [],
        "demand_labels": [],
        "colorbar": None,
    }

    if show_density:
        values, top = _density_image(scenario, positions, density_resolution)
        norm = LogNorm(vmin=top * 10.0**-density_decades, vmax=top, clip=True)
        cmap = matplotlib.colormaps["viridis"].with_extremes(bad="white")
        artists["density"] = ax.imshow(
            values,
            origin="lower",
            extent=(xmin, xmax, ymin, ymax),
            norm=norm,
            cmap=cmap,
            interpolation="none",
            zorder=0,
        )
        if colorbar is not False:
            kwargs = {"cax": colorbar} if colorbar is not True else {"ax": ax}
            artists["colorbar"] = ax.figure.colorbar(artists["density"], label=r"density $\sum_j \phi_j$", **kwargs)

    region = np.vstack([scenario.region, scenario.region[:1]])
    ax.plot(region[:, 0], region[:, 1], color="black", linewidth=1.5, zorder=1)

    member = scenario.membership
    if show_cells and coverage is not None:
        for j, rings in enumerate(_cell_rings(coverage)):
            colour = PARTITION_COLOURS[j % len(PARTITION_COLOURS)]
            # partitions overlap; different dash patterns keep coincident edges apart
            lc = LineCollection(
                rings, colors=colour, linewidths=1.2, linestyles="solid" if j == 0 else (0, (4, 2 + j)), zorder=2
            )
            ax.add_collection(lc)
            artists["cells"].append(lc)

    if show_centroids and coverage is not None:
        js, segments = _centroid_segments(coverage, positions)
        if len(js):
            colours = [PARTITION_COLOURS[j % len(PARTITION_COLOURS)] for j in js]
            artists["centroid_lines"] = ax.add_collection(
                LineCollection(segments, colors=colours, linewidths=0.8, zorder=3)
            )
            artists["centroids"] = ax.scatter(
                segments[:, 1, 0], segments[:, 1, 1], s=14, c=colours, edgecolors="black", linewidths=0.5, zorder=4
            )

    demand_colours = [PARTITION_COLOURS[j % len(PARTITION_COLOURS)] for j in range(scenario.num_demands)]
    mu = scenario.demand_locations
    ax.scatter(mu[:, 0], mu[:, 1], marker="x", s=110, c="black", linewidths=4.0, zorder=5)
    artists["demands"] = ax.scatter(mu[:, 0], mu[:, 1], marker="x", s=90, c=demand_colours, linewidths=2.2, zorder=6)
    # robots in no partition are drawn grey: they contribute nothing and do not move
    faces = np.where(member.any(axis=0), "white", "0.6")
    artists["robots"] = ax.scatter(
        positions[:, 0], positions[:, 1], s=55, c=faces, edgecolors="black", linewidths=1.0, zorder=7
    )

    if show_labels:
        dx = 0.025 * max(width, height)
        box = {"boxstyle": "round,pad=0.15", "facecolor": "white", "alpha": 0.7, "linewidth": 0}
        for points, quantities, key, style in (
            (positions, scenario.supplies, "robot_labels", {"fontsize": 7}),
            (mu, scenario.demands, "demand_labels", {"fontsize": 8, "fontweight": "bold"}),
        ):
            for (x, y), q in zip(points, quantities):
                side, align = _label_side(x, xmin, xmax)
                artists[key].append(
                    ax.text(x + side * dx, y, _quantities(q), ha=align, va="center", bbox=box, zorder=8, **style)
                )

    pad = 0.02 * max(width, height)
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    if title is not None:
        ax.set_title(title, fontsize=9)
    return artists


def require_interactive_backend() -> str:
    """The name of matplotlib's pyplot backend if it can show a window; ``ValueError`` if not.

    ``render_mode="human"`` draws into a pyplot window. Under a non-interactive backend (Agg on
    a machine without a display, or ``MPLBACKEND=Agg``) that window would never appear and
    ``render()`` would quietly do nothing, so the environments refuse the mode instead.
    """
    import matplotlib.pyplot as plt
    from matplotlib.backends import BackendFilter, backend_registry

    backend = plt.get_backend()  # resolves matplotlib's automatic choice (Agg without a display)
    if backend.lower() in backend_registry.list_builtin(BackendFilter.NON_INTERACTIVE):
        raise ValueError(
            f"render_mode='human' needs an interactive matplotlib backend (a display), but the backend is "
            f"{backend!r}; use render_mode='rgb_array' (e.g. with gymnasium.wrappers.RecordVideo) or set "
            "MPLBACKEND (e.g. TkAgg) on a machine with a display"
        )
    return backend


class ConfigurationRenderer:
    """Frames of a configuration for the environments' ``render()``.

    Args:
        human: draw into a pyplot window (``render_mode="human"``) instead of off-screen.
        fps: frames per second a human window is paced at.
        width: frame width in pixels (the height follows the region's aspect ratio, fixed at
            the first frame so that videos keep one size).
        dpi: resolution of the figure.
    """

    def __init__(self, *, human: bool = False, fps: float = 10.0, width: int = 560, dpi: int = 100) -> None:
        self.human = human
        self.fps = fps
        self.width = width
        self.dpi = dpi
        self.density_resolution = 100
        self._fig = None
        self._ax = None
        self._cax = None
        self._scenario = None
        self._artists: dict[str, Any] = {}
        self._dynamic: list = []
        self._background = None
        self._label_boxes = None
        self._label_sizes = np.zeros((0, 2))

    def _setup(self, scenario: Scenario) -> None:
        xmin, ymin, xmax, ymax = scenario.bounds
        aspect = (ymax - ymin) / (xmax - xmin)
        w_in = self.width / self.dpi
        plot_w = 0.78 * w_in  # room on the right for the colour bar
        h_in = max(2.4, plot_w * aspect + 0.65)  # plus the title and tick labels
        if self.human:
            import matplotlib.pyplot as plt

            self._fig = plt.figure(figsize=(w_in, h_in), dpi=self.dpi)
            plt.show(block=False)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg

            self._fig = Figure(figsize=(w_in, h_in), dpi=self.dpi)
            FigureCanvasAgg(self._fig)
        bottom, top = 0.3 / h_in, 1.0 - 0.35 / h_in
        self._ax = self._fig.add_axes((0.06, bottom, 0.76, top - bottom))
        self._cax = self._fig.add_axes((0.86, bottom, 0.03, top - bottom))

    def draw(
        self, scenario: Scenario, positions: np.ndarray, coverage: Coverage | None = None, title: str | None = None
    ) -> np.ndarray | None:
        """Draw a frame; returns it as uint8 (H, W, 3) off-screen, None in a window.

        The first frame of a scenario draws everything and keeps the static parts (axes,
        ticks, colour bar) as a bitmap; later frames of the same scenario move the existing
        artists and redraw only those on top of it (blitting: rebuilding the axes and their
        tick labels every frame costs several times more). The colour scale is fixed at the
        first frame of a scenario so that a video's colours are comparable across frames.
        """
        positions = np.asarray(positions, dtype=np.float64)
        if coverage is None:
            coverage = evaluate(scenario, positions)
        if self._fig is None:
            self._setup(scenario)
        canvas = self._fig.canvas
        if scenario is not self._scenario:
            self._ax.clear()
            self._cax.clear()
            self._artists = draw_configuration(
                self._ax,
                scenario,
                positions,
                coverage,
                colorbar=self._cax,
                title=title if title is not None else "",
                density_resolution=self.density_resolution,
            )
            self._ax.tick_params(labelsize=7)
            self._cax.tick_params(labelsize=7)
            self._replace_label_boxes(scenario, positions)
            self._dynamic = [a for a in self._ax.get_children() if a not in self._static_children()]
            for artist in self._dynamic:
                artist.set_animated(True)
            canvas.draw()  # everything but the animated artists
            self._background = canvas.copy_from_bbox(self._fig.bbox)
            self._scenario = scenario
        else:
            self._update(scenario, positions, coverage, title)
        canvas.restore_region(self._background)
        for artist in sorted(self._dynamic, key=lambda a: a.get_zorder()):
            self._ax.draw_artist(artist)
        if self.human:
            import matplotlib.pyplot as plt

            canvas.blit(self._fig.bbox)
            # a non-interactive backend (Agg on a headless machine) has no event loop to pump
            if getattr(canvas, "required_interactive_framework", None) is not None:
                plt.pause(1.0 / self.fps)
            return None
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def _replace_label_boxes(self, scenario: Scenario, positions: np.ndarray) -> None:
        """Swap the labels' rounded boxes for one PolyCollection of rectangles.

        Each Text's own box is a separate patch draw; one collection halves the frame time.
        """
        art = self._artists
        texts = art["robot_labels"] + art["demand_labels"]
        if not texts:
            self._label_boxes = None
            return
        renderer = self._fig.canvas.get_renderer()
        to_data = self._ax.transData.inverted()
        sizes = []
        for text in texts:
            ext = text.get_window_extent(renderer)
            (x0, y0), (x1, y1) = to_data.transform([(ext.x0, ext.y0), (ext.x1, ext.y1)])
            sizes.append((x1 - x0, y1 - y0))
            text.set_bbox(None)
        self._label_sizes = np.array(sizes)
        self._label_boxes = PolyCollection(
            self._box_vertices(scenario, positions), facecolors="white", alpha=0.7, linewidths=0, zorder=7.5
        )
        self._ax.add_collection(self._label_boxes)

    def _box_vertices(self, scenario: Scenario, positions: np.ndarray) -> np.ndarray:
        """(T, 4, 2) rectangles behind the labels at their current anchors and alignments."""
        texts = self._artists["robot_labels"] + self._artists["demand_labels"]
        anchors = np.array([t.get_position() for t in texts], dtype=np.float64)
        right = np.array([t.get_horizontalalignment() == "right" for t in texts])
        w, h = self._label_sizes[:, 0], self._label_sizes[:, 1]
        pad = 0.25 * h
        x0 = np.where(right, anchors[:, 0] - w, anchors[:, 0]) - pad
        x1 = x0 + w + 2 * pad
        y0, y1 = anchors[:, 1] - h / 2 - pad, anchors[:, 1] + h / 2 + pad
        return np.stack([np.stack([x0, y0], 1), np.stack([x1, y0], 1), np.stack([x1, y1], 1), np.stack([x0, y1], 1)], 1)

    def _static_children(self) -> list:
        """Axes children that never change within a scenario: axis lines, ticks, spines."""
        ax = self._ax
        return [ax.xaxis, ax.yaxis, ax.patch, *ax.spines.values()]

    def _update(self, scenario: Scenario, positions: np.ndarray, coverage: Coverage, title: str | None) -> None:
        art = self._artists
        values, _ = _density_image(scenario, positions, self.density_resolution)
        art["density"].set_data(values)
        for lc, rings in zip(art["cells"], _cell_rings(coverage)):
            lc.set_segments(rings)
        if art["centroids"] is not None:
            _, segments = _centroid_segments(coverage, positions)
            art["centroid_lines"].set_segments(segments)
            art["centroids"].set_offsets(segments[:, 1])
        art["robots"].set_offsets(positions)
        xmin, ymin, xmax, ymax = scenario.bounds
        dx = 0.025 * max(xmax - xmin, ymax - ymin)
        for text, (x, y) in zip(art["robot_labels"], positions):
            side, align = _label_side(x, xmin, xmax)
            text.set_position((x + side * dx, y))
            text.set_horizontalalignment(align)
        if self._label_boxes is not None:
            self._label_boxes.set_verts(self._box_vertices(scenario, positions))
        if title is not None:
            self._ax.set_title(title, fontsize=9)

    def close(self) -> None:
        """Release the figure (and close its window)."""
        if self._fig is not None and self.human:
            import matplotlib.pyplot as plt

            plt.close(self._fig)
        self._fig = self._ax = self._cax = self._scenario = None
        self._artists = {}
