"""Drawing a coverage configuration, as in the paper's Figs. 1 and 3 (`draw_configuration`), and
the environments' frames (`ConfigurationRenderer`). matplotlib is imported here only."""

from __future__ import annotations

from typing import Any

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

from supply_env.maths import density
from supply_env.maths.coverage import Coverage, evaluate
from supply_env.problem.scenario import Scenario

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

    Summed in log space (`supply_env.maths.density`), so kernels that underflow on a large arena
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


#: Where a label may go relative to its marker, in order of preference: right (as in the
#: paper), left, above, below, then the diagonals. (x direction, y direction, ha, va).
_LABEL_SPOTS = (
    (1.0, 0.0, "left", "center"),
    (-1.0, 0.0, "right", "center"),
    (0.0, 1.0, "center", "bottom"),
    (0.0, -1.0, "center", "top"),
    (1.0, 1.0, "left", "bottom"),
    (1.0, -1.0, "left", "top"),
    (-1.0, 1.0, "right", "bottom"),
    (-1.0, -1.0, "right", "top"),
)


def _overlap_area(box: np.ndarray, others: np.ndarray) -> np.ndarray:
    """Intersection areas of one box (4,) = (x0, y0, x1, y1) with each of ``others`` (K, 4)."""
    w = np.minimum(box[2], others[:, 2]) - np.maximum(box[0], others[:, 0])
    h = np.minimum(box[3], others[:, 3]) - np.maximum(box[1], others[:, 1])
    return np.clip(w, 0.0, None) * np.clip(h, 0.0, None)


def place_labels(
    anchors: np.ndarray,
    sizes: np.ndarray,
    offset: float,
    limits: tuple[float, float, float, float],
    markers: np.ndarray,
) -> tuple[np.ndarray, list[str], list[str], np.ndarray]:
    """Greedy label placement: no label outside ``limits``, as little overlap as possible.

    Each label (in the order given) takes the first spot of `_LABEL_SPOTS` that lies inside
    ``limits`` = (xmin, ymin, xmax, ymax) and minimises its overlap with the labels already
    placed plus (at a tenth of the weight) with the ``markers`` boxes (M, 4). Spots outside the
    limits are used only when every spot is (a label wider than the plot).

    Args:
        anchors: (T, 2) marker positions the labels belong to.
        sizes: (T, 2) label box widths and heights (data units, padding included).
        offset: distance from the marker to the nearest side of its label's box.
        limits: the plot's visible area.
        markers: (M, 2 + 2) boxes of the markers labels should not hide.

    Returns:
        Text anchor points (T, 2), horizontal and vertical alignments, and the boxes (T, 4).
    """
    xmin, ymin, xmax, ymax = limits
    points = np.empty((len(anchors), 2))
    boxes = np.empty((len(anchors), 4))
    has, vas = [], []
    for t, ((x, y), (w, h)) in enumerate(zip(anchors, sizes)):
        best, best_score = 0, None
        for k, (sx, sy, ha, va) in enumerate(_LABEL_SPOTS):
            px, py = x + sx * offset, y + sy * offset
            x0 = px if ha == "left" else px - w if ha == "right" else px - w / 2
            y0 = py - h / 2 if va == "center" else py if va == "bottom" else py - h
            box = np.array([x0, y0, x0 + w, y0 + h])
            outside = max(xmin - box[0], 0.0) + max(box[2] - xmax, 0.0) + max(ymin - box[1], 0.0)
            outside += max(box[3] - ymax, 0.0)
            overlap = float(_overlap_area(box, boxes[:t]).sum()) + 0.1 * float(_overlap_area(box, markers).sum())
            score = (outside > 0.0, overlap, k)
            if best_score is None or score < best_score:
                best, best_score = k, score
                points[t] = px, py
                boxes[t] = box
        has.append(_LABEL_SPOTS[best][2])
        vas.append(_LABEL_SPOTS[best][3])
    return points, has, vas, boxes


def _data_per_pixel(ax) -> np.ndarray:
    """(2,) data units per display pixel along x and y, after the equal-aspect adjustment."""
    ax.apply_aspect()
    inverse = ax.transData.inverted()
    (x0, y0), (x1, y1) = inverse.transform([(0.0, 0.0), (1.0, 1.0)])
    return np.array([abs(x1 - x0), abs(y1 - y0)])


def _text_sizes(ax, texts: list) -> np.ndarray:
    """(T, 2) width and height of each text in data units (padding of its box included)."""
    scale = _data_per_pixel(ax)
    canvas = ax.figure.canvas
    renderer = canvas.get_renderer() if hasattr(canvas, "get_renderer") else None
    sizes = []
    for text in texts:
        if renderer is not None:
            ext = text.get_window_extent(renderer)
            w, h = ext.width, ext.height
        else:  # no renderer to measure with: a monospace-like estimate from the font size
            size_px = text.get_fontsize() * ax.figure.dpi / 72.0
            w, h = 0.6 * size_px * len(text.get_text()), 1.2 * size_px
        pad = 0.25 * h
        sizes.append(((w + 2 * pad) * scale[0], (h + 2 * pad) * scale[1]))
    return np.array(sizes).reshape(-1, 2)


def _marker_boxes(ax, centres: np.ndarray, radius_pt: float) -> np.ndarray:
    """(M, 4) square boxes of markers of ``radius_pt`` points around ``centres``."""
    half = radius_pt * ax.figure.dpi / 72.0 * _data_per_pixel(ax)
    return np.column_stack([centres - half, centres + half])


def _arrange_labels(ax, artists: dict[str, Any], scenario: Scenario, positions: np.ndarray) -> np.ndarray:
    """Place the demand labels, then the robot labels (`place_labels`); returns their boxes."""
    texts = artists["demand_labels"] + artists["robot_labels"]
    if not texts:
        return np.zeros((0, 4))
    if "label_sizes" not in artists:  # measured once: the texts never change within a scenario
        artists["label_sizes"] = _text_sizes(ax, texts)
    anchors = np.concatenate([scenario.demand_locations, positions])
    xlo, xhi = ax.get_xlim()
    ylo, yhi = ax.get_ylim()
    xmin, ymin, xmax, ymax = scenario.bounds
    offset = 0.022 * max(xmax - xmin, ymax - ymin)
    markers = _marker_boxes(ax, anchors, 5.0)
    points, has, vas, boxes = place_labels(anchors, artists["label_sizes"], offset, (xlo, ylo, xhi, yhi), markers)
    for text, point, ha, va in zip(texts, points, has, vas):
        text.set_position(tuple(point))
        text.set_horizontalalignment(ha)
        text.set_verticalalignment(va)
    return boxes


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
    legend: bool | Any = False,
) -> dict[str, Any]:
    """Draw one configuration on ``ax``, recognisably the paper's Figs. 1 and 3.

    - heat map of the total density ``sum_j phi_j`` on a log colour scale (viridis), spanning
      ``density_decades`` decades below its maximum (lower values get the lowest colour);
    - Voronoi boundaries of each partition j in ``PARTITION_COLOURS[j]``;
    - robots as white discs, their supplies ``[s_i^1, ...]`` printed to the right;
    - demands as crosses in their partition's colour, demands ``[d_j^1, ...]`` to the right;
    - each cell's centroid as a small dot in the partition's colour, joined to its robot;
    - axis labels in metres, and optionally a legend of these marks.

    Labels are placed by `place_labels`: never outside the axes, and where they can, clear of
    each other and of the markers.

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
        legend: False, True (a legend below ``ax``), or a ``Figure`` to put it at the bottom of.

    Returns:
        The artists by name: ``"density"`` (AxesImage or None), ``"cells"`` (list of
        LineCollection, one per partition), ``"robots"``, ``"demands"``, ``"centroids"``
        (PathCollections or None), ``"centroid_lines"`` (LineCollection or None),
        ``"robot_labels"``, ``"demand_labels"`` (lists of Text), ``"label_boxes"`` (the
        PolyCollection behind them), ``"colorbar"`` and ``"legend"``.
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.shape != (scenario.num_robots, 2):
        raise ValueError(f"positions must have shape ({scenario.num_robots}, 2), got {positions.shape}")
    if coverage is None and (show_cells or show_centroids):
        coverage = evaluate(scenario, positions, tau=tau)
    artists: dict[str, Any] = dict.fromkeys(
        ("density", "robots", "demands", "centroids", "centroid_lines", "label_boxes", "colorbar", "legend")
    )
    artists.update(cells=[], robot_labels=[], demand_labels=[])
    if show_density:
        _draw_density(ax, scenario, positions, density_resolution, density_decades, colorbar, artists)
    region = np.vstack([scenario.region, scenario.region[:1]])
    ax.plot(region[:, 0], region[:, 1], color="black", linewidth=1.5, zorder=1)
    if show_cells and coverage is not None:
        for j, rings in enumerate(_cell_rings(coverage)):
            lc = LineCollection(rings, colors=_colour(j), linewidths=1.2, linestyles=_dashes(j), zorder=2)
            ax.add_collection(lc)
            artists["cells"].append(lc)
    if show_centroids and coverage is not None:
        _draw_centroids(ax, coverage, positions, artists)
    _draw_markers(ax, scenario, positions, artists)
    _set_frame(ax, scenario, title)
    if show_labels:
        _draw_labels(ax, scenario, positions, artists)
    if legend:
        artists["legend"] = _legend(ax, scenario, legend)
    return artists


def _colour(j: int) -> str:
    """Line and marker colour of partition j."""
    return PARTITION_COLOURS[j % len(PARTITION_COLOURS)]


def _dashes(j: int) -> Any:
    """Line style of partition j's boundaries: partitions overlap, and different dash patterns
    keep coincident edges apart."""
    return "solid" if j == 0 else (0, (4, 2 + j))


def _draw_density(ax, scenario: Scenario, positions, resolution: int, decades: float, colorbar, artists) -> None:
    """The heat map of ``sum_j phi_j`` on a log scale ``decades`` deep, and its colour bar."""
    xmin, ymin, xmax, ymax = scenario.bounds
    values, top = _density_image(scenario, positions, resolution)
    artists["density"] = ax.imshow(
        values,
        origin="lower",
        extent=(xmin, xmax, ymin, ymax),
        norm=LogNorm(vmin=top * 10.0**-decades, vmax=top, clip=True),
        cmap=matplotlib.colormaps["viridis"].with_extremes(bad="white"),
        interpolation="none",
        zorder=0,
    )
    if colorbar is not False:
        kwargs = {"cax": colorbar} if colorbar is not True else {"ax": ax}
        artists["colorbar"] = ax.figure.colorbar(artists["density"], label=r"density $\sum_j \phi_j$", **kwargs)


def _draw_centroids(ax, coverage: Coverage, positions: np.ndarray, artists) -> None:
    """Each member cell's centroid, joined to its robot, in its partition's colour."""
    js, segments = _centroid_segments(coverage, positions)
    if not len(js):
        return
    colours = [_colour(j) for j in js]
    artists["centroid_lines"] = ax.add_collection(
        # matplotlib takes an (N, 2, 2) array; its stub says Sequence only
        LineCollection(segments, colors=colours, linewidths=0.8, zorder=3)  # pyright: ignore[reportArgumentType]
    )
    artists["centroids"] = ax.scatter(
        segments[:, 1, 0], segments[:, 1, 1], s=14, c=colours, edgecolors="black", linewidths=0.5, zorder=4
    )


def _draw_markers(ax, scenario: Scenario, positions: np.ndarray, artists) -> None:
    """Demands as outlined crosses in their partition's colour, robots as discs."""
    mu = scenario.demand_locations
    ax.scatter(mu[:, 0], mu[:, 1], marker="x", s=110, c="black", linewidths=4.0, zorder=5)
    colours = [_colour(j) for j in range(scenario.num_demands)]
    artists["demands"] = ax.scatter(mu[:, 0], mu[:, 1], marker="x", s=90, c=colours, linewidths=2.2, zorder=6)
    # robots in no partition are drawn grey: they contribute nothing and do not move
    faces = np.where(scenario.membership.any(axis=0), "white", "0.6")
    artists["robots"] = ax.scatter(
        positions[:, 0], positions[:, 1], s=55, c=faces, edgecolors="black", linewidths=1.0, zorder=7
    )


def _set_frame(ax, scenario: Scenario, title: str | None) -> None:
    """Limits with a small margin around the region, equal aspect, axis labels in metres."""
    xmin, ymin, xmax, ymax = scenario.bounds
    pad = 0.02 * max(xmax - xmin, ymax - ymin)
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)", fontsize=8)
    ax.set_ylabel("y (m)", fontsize=8)
    if title is not None:
        ax.set_title(title, fontsize=9)


def _draw_labels(ax, scenario: Scenario, positions: np.ndarray, artists) -> None:
    """The demands' and robots' quantities, placed by `place_labels` on white boxes."""
    for points, quantities, key, style in (
        (scenario.demand_locations, scenario.demands, "demand_labels", {"fontsize": 8, "fontweight": "bold"}),
        (positions, scenario.supplies, "robot_labels", {"fontsize": 7}),
    ):
        for (x, y), q in zip(points, quantities):
            artists[key].append(ax.text(x, y, _quantities(q), va="center", zorder=8, **style))
    boxes = _arrange_labels(ax, artists, scenario, positions)
    artists["label_boxes"] = PolyCollection(  # an (N, 4, 2) array, which the stub's Sequence omits
        _rectangles(boxes),  # pyright: ignore[reportArgumentType]
        facecolors="white",
        alpha=0.7,
        linewidths=0,
        zorder=7.5,
    )
    ax.add_collection(artists["label_boxes"])


def _rectangles(boxes: np.ndarray) -> np.ndarray:
    """(T, 4, 2) corners of the (T, 4) boxes (x0, y0, x1, y1)."""
    x0, y0, x1, y1 = boxes.T
    return np.stack([np.stack([x0, y0], 1), np.stack([x1, y0], 1), np.stack([x1, y1], 1), np.stack([x0, y1], 1)], 1)


def _legend(ax, scenario: Scenario, where: Any):
    """What each mark means: robots, demands, centroids and each partition's boundaries.

    ``where`` True puts it below the axes; a matplotlib ``Figure`` draws it there instead (at
    the figure's bottom, so an animated frame keeps it in its static background)."""
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], marker="o", ls="none", ms=7, mfc="white", mec="black", label="robot [supplies]"),
        Line2D([], [], marker="x", ls="none", ms=8, mew=2.2, color="black", label="demand [amounts]"),
        Line2D(
            [], [], marker="o", ls="-", ms=4, lw=0.8, mfc="white", mec="black", color="white", label="cell centroid"
        ),
    ]
    if not scenario.membership.any(axis=0).all():
        handles.append(
            Line2D([], [], marker="o", ls="none", ms=7, mfc="0.6", mec="black", label="robot in no partition")
        )
    for j in range(scenario.num_demands):
        handles.append(Line2D([], [], color=_colour(j), lw=1.2, ls=_dashes(j), label=f"cells, demand {j}"))
    common = dict(handles=handles, fontsize=7, ncol=4, facecolor="0.4", framealpha=1.0, labelcolor="white")
    if where is True:
        return ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), **common)
    return where.legend(loc="lower center", bbox_to_anchor=(0.5, 0.005), **common)


def require_interactive_backend() -> str:
    """The name of matplotlib's pyplot backend if it can show a window; ``ValueError`` if not.

    ``render_mode="human"`` draws into a pyplot window. Under a non-interactive backend (Agg on
    a machine without a display, or ``MPLBACKEND=Agg``) that window would never appear and
    ``render()`` would quietly do nothing, so the environments refuse the mode instead.
    """
    import matplotlib.pyplot as plt
    from matplotlib.backends.registry import BackendFilter, backend_registry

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

    Each frame shows `draw_configuration`'s layers with axis labels, a colour bar and a legend
    below the plot. The frame's height follows the region's aspect ratio and is rounded to an
    even number of pixels (as is the width): video encoders' yuv420p needs both even.

    Args:
        human: draw into a pyplot window (``render_mode="human"``) instead of off-screen.
        fps: frames per second a human window is paced at.
        width: frame width in pixels, rounded up to even (the height is fixed at the first
            frame so that videos keep one size).
        dpi: resolution of the figure.
    """

    def __init__(self, *, human: bool = False, fps: float = 10.0, width: int = 560, dpi: int = 100) -> None:
        self.human = human
        self.fps = fps
        self.width = width + width % 2
        self.dpi = dpi
        self.density_resolution = 100
        self._fig: Figure | None = None
        self._ax: Axes | None = None
        self._cax: Axes | None = None
        self._scenario: Scenario | None = None
        self._artists: dict[str, Any] = {}
        self._dynamic: list = []
        self._background = None

    def _setup(self, scenario: Scenario) -> tuple[Figure, Axes, Axes]:
        xmin, ymin, xmax, ymax = scenario.bounds
        aspect = (ymax - ymin) / (xmax - xmin)
        w_in = self.width / self.dpi
        plot_w = 0.74 * w_in  # room on the left for the y label and on the right for the colour bar
        legend_rows = 1 + (3 + scenario.num_demands + 1) // 4  # four entries per row
        below = 0.52 + 0.17 * legend_rows  # x tick labels, x label and the legend (inches)
        above = 0.3  # the title
        height_px = int(np.ceil(max(2.4, plot_w * aspect + below + above) * self.dpi))
        height_px += height_px % 2  # yuv420p: even height
        h_in = height_px / self.dpi
        if self.human:
            import matplotlib.pyplot as plt

            fig = plt.figure(figsize=(w_in, h_in), dpi=self.dpi)
            plt.show(block=False)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg

            fig = Figure(figsize=(w_in, h_in), dpi=self.dpi)
            FigureCanvasAgg(fig)
        bottom, top = below / h_in, 1.0 - above / h_in
        ax = fig.add_axes((0.1, bottom, 0.72, top - bottom))
        cax = fig.add_axes((0.86, bottom, 0.03, top - bottom))
        self._fig, self._ax, self._cax = fig, ax, cax
        return fig, ax, cax

    def draw(
        self, scenario: Scenario, positions: np.ndarray, coverage: Coverage | None = None, title: str | None = None
    ) -> np.ndarray | None:
        """Draw a frame; returns it as uint8 (H, W, 3) off-screen, None in a window.

        The first frame of a scenario draws everything and keeps the static parts (axes,
        ticks, colour bar, legend) as a bitmap; later frames of the same scenario move the
        existing artists and redraw only those on top of it (blitting: rebuilding the axes and
        their tick labels every frame costs several times more). The colour scale is fixed at
        the first frame of a scenario so that a video's colours are comparable across frames.
        """
        positions = np.asarray(positions, dtype=np.float64)
        if coverage is None:
            coverage = evaluate(scenario, positions)
        if self._fig is None or self._ax is None or self._cax is None:
            fig, ax, cax = self._setup(scenario)
        else:
            fig, ax, cax = self._fig, self._ax, self._cax
        canvas = fig.canvas
        if scenario is not self._scenario:
            ax.clear()
            cax.clear()
            for old in fig.legends:
                old.remove()
            self._artists = draw_configuration(
                ax,
                scenario,
                positions,
                coverage,
                colorbar=cax,
                title=title if title is not None else "",
                density_resolution=self.density_resolution,
                legend=fig,
            )
            ax.tick_params(labelsize=7)
            cax.tick_params(labelsize=7)
            static = [ax.xaxis, ax.yaxis, ax.patch, *ax.spines.values()]  # never change within a scenario
            self._dynamic = [a for a in ax.get_children() if a not in static]
            for artist in self._dynamic:
                artist.set_animated(True)
            canvas.draw()  # everything but the animated artists
            self._background = canvas.copy_from_bbox(fig.bbox)  # pyright: ignore[reportAttributeAccessIssue]  (Agg and interactive canvases have it; the base class stub does not)
            self._scenario = scenario
        else:
            self._update(ax, scenario, positions, coverage, title)
        canvas.restore_region(self._background)  # pyright: ignore[reportAttributeAccessIssue]  (as above)
        for artist in sorted(self._dynamic, key=lambda a: a.get_zorder()):
            ax.draw_artist(artist)
        if self.human:
            import matplotlib.pyplot as plt

            canvas.blit(fig.bbox)
            # a non-interactive backend (Agg on a headless machine) has no event loop to pump
            if getattr(canvas, "required_interactive_framework", None) is not None:
                plt.pause(1.0 / self.fps)
            return None
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()  # pyright: ignore[reportAttributeAccessIssue]  (Agg canvas)

    def _update(
        self, ax: Axes, scenario: Scenario, positions: np.ndarray, coverage: Coverage, title: str | None
    ) -> None:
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
        if art["label_boxes"] is not None:
            art["label_boxes"].set_verts(_rectangles(_arrange_labels(ax, art, scenario, positions)))
        if title is not None:
            ax.set_title(title, fontsize=9)

    def close(self) -> None:
        """Release the figure (and close its window)."""
        if self._fig is not None and self.human:
            import matplotlib.pyplot as plt

            plt.close(self._fig)
        self._fig = self._ax = self._cax = None
        self._scenario = None
        self._artists = {}
