"""The report's figures (the paper's figs. 8–11 and 14) as PNG bytes, drawn with matplotlib's Agg canvas.

No pyplot: every figure is a `matplotlib.figure.Figure` on its own `FigureCanvasAgg`, so nothing global
(backend, rcParams, open figures) changes. PNGs carry no software/date metadata, so the same inputs give
the same bytes.

Geometry helpers (`mesh_section`, `printed_section`) are numpy / shapely on whole arrays; loops run over
layers or holes only.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np

from holeopt.errors import UserError

DPI = 100
MAX_MESH_FACES = 20000  # facets drawn per 3D view; the rest are subsampled
GRID_BUDGET = 1.5e8  # facets × grid points of the WVE landscape
CASE_COLOURS = ("#7f7f7f", "#1f77b4", "#d62728")  # original/uniform, optimal/uniform, optimal/adaptive


def _threshold_label(threshold: float, d_min: float) -> str:
    """The legend of the cusp threshold line: below the minimum layer height, layers at it may exceed it."""
    note = f" (layers at the {d_min:g} mm minimum may exceed it)" if threshold < d_min else ""
    return f"threshold δmax = {threshold} mm{note}"


def _mpl():
    """matplotlib's Figure and Agg canvas, or a UserError saying how to install it."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise UserError("`stl2gcode report` needs matplotlib; install it with: pip install 'stl2gcode[report]'") from None
    return Figure, FigureCanvasAgg


def new_figure(width: float, height: float):
    Figure, Canvas = _mpl()
    fig = Figure(figsize=(width, height), dpi=DPI)
    Canvas(fig)
    return fig


def png_bytes(fig) -> bytes:
    """The figure as PNG without metadata that changes between runs."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    return buf.getvalue()


def hole_colours(count: int) -> list:
    """`count` distinct RGBA colours (tab10, then tab20 for more)."""
    from matplotlib import colormaps

    cmap = colormaps["tab10" if count <= 10 else "tab20"]
    n = 10 if count <= 10 else 20
    return [cmap(i % n) for i in range(count)]


def hole_label(hole) -> str:
    return hole.name or f"CH{hole.id}"


# ------------------------------------------------------------------------------------------------
# fig. 8: the mesh with its holes


def _shade(normals: np.ndarray, base: np.ndarray) -> np.ndarray:
    """(F, 4) colours: `base` (F, 4) dimmed by a fixed light direction (Lambert + ambient)."""
    light = np.array([0.35, -0.45, 0.82])
    light /= np.linalg.norm(light)
    lam = np.abs(normals @ light)
    f = 0.45 + 0.55 * lam
    out = base.copy()
    out[:, :3] = base[:, :3] * f[:, None]
    return out


def _draw_mesh(ax, vertices, faces, normals, hole_facets, colours, labels, centres, rng):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    F = len(faces)
    owner = np.full(F, -1)
    for i, facets in enumerate(hole_facets):
        owner[np.asarray(facets, dtype=np.int64)] = i
    keep = np.arange(F)
    rest = np.flatnonzero(owner < 0)
    in_hole = np.flatnonzero(owner >= 0)
    if F > MAX_MESH_FACES:
        budget = max(MAX_MESH_FACES - len(in_hole), MAX_MESH_FACES // 4)
        rest = np.sort(rng.choice(rest, size=min(budget, len(rest)), replace=False))
        if len(in_hole) > MAX_MESH_FACES:
            in_hole = np.sort(rng.choice(in_hole, size=MAX_MESH_FACES, replace=False))
        keep = np.concatenate([rest, in_hole])
    base = np.tile(np.array([[0.82, 0.82, 0.80, 1.0]]), (len(keep), 1))
    o = owner[keep]
    if len(colours):
        base[o >= 0] = np.asarray(colours)[o[o >= 0]]
    n = np.asarray(normals, dtype=np.float64)[keep]
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)
    tris = vertices[faces[keep]]
    shaded = _shade(n, base)
    coll = Poly3DCollection(tris, facecolors=shaded, edgecolors=shaded, linewidths=0.3)  # edges close the seams
    ax.add_collection3d(coll)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)  # welded meshes use every vertex
    span = np.maximum(hi - lo, 1e-6)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(span)
    for colour, label, c in zip(colours, labels, centres):
        ax.text(c[0], c[1], c[2] + 0.04 * span.max(), label, color="black", fontsize=8, ha="center", zorder=10,
                bbox={"boxstyle": "round,pad=0.2", "fc": colour, "ec": "black", "lw": 0.5, "alpha": 0.85})
    ax.set_xlabel("X (mm)", fontsize=8)
    ax.set_ylabel("Y (mm)", fontsize=8)
    ax.set_zlabel("Z (mm)", fontsize=8)
    ax.tick_params(labelsize=7)


def figure_holes(analysis) -> bytes:
    """Fig. 8: the part as in the STL and turned to the chosen orientation, each hole coloured and labelled."""
    import mpl_toolkits.mplot3d  # noqa: F401  (registers the 3d projection)
    from matplotlib.patches import Patch

    mesh, holes, o = analysis.mesh, analysis.holes, analysis.orientation
    colours = hole_colours(len(holes))
    labels = [hole_label(h) for h in holes]
    facets = [h.facets for h in holes]
    fig = new_figure(12.0, 5.6)
    rng = np.random.default_rng(0)
    views = (
        ("as in the STL (original orientation)", mesh, np.eye(3)),
        (f"chosen orientation θx = {o.theta_x:.1f}°, θy = {o.theta_y:.1f}°", analysis.oriented, o.rotation),
    )
    for k, (title, m, rot) in enumerate(views):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        ax.view_init(elev=22, azim=-58)
        centres = np.array([rot @ h.center for h in holes]).reshape(-1, 3)
        if k == 1 and len(centres):  # the oriented mesh rests on z = 0
            centres[:, 2] -= float((mesh.vertices @ rot.T)[:, 2].min())
        _draw_mesh(ax, m.vertices, m.faces, m.normals, facets, colours, labels, centres, rng)
        ax.set_title(title, fontsize=10)
    weights = analysis.weights
    handles = []
    for h, colour, label in zip(holes, colours, labels):
        w = "rest" if h.id in weights.rest_ids else f"ω = {weights.omega.get(h.id, 0.0):.3f}"
        handles.append(Patch(facecolor=colour, edgecolor="black", lw=0.5, label=f"{label}: Ø {h.diameter:.2f} × {h.depth:.2f} mm, {w}"))
    if handles:
        fig.legend(handles=handles, loc="lower center", ncol=min(3, len(handles)), fontsize=8, frameon=False)
    else:
        fig.text(0.5, 0.04, "no circular hole detected", ha="center", fontsize=10)
    fig.subplots_adjust(left=0.02, right=0.98, top=0.93, bottom=0.08 + 0.035 * ((len(handles) + 2) // 3), wspace=0.05)
    return png_bytes(fig)


# ------------------------------------------------------------------------------------------------
# fig. 9: the WVE landscape


def landscape_grid(n_facets: int) -> int:
    """Grid points per axis over [0°, 180°] (1° steps unless the mesh is large)."""
    n = int(np.sqrt(GRID_BUDGET / max(n_facets, 1)))
    return int(np.clip(n, 46, 181))


def wve_landscape(analysis, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(angles (n,), values (n, n) indexed [θy, θx]) of the analysis' WVE objective, mm³."""
    from holeopt.orientation import direction_for_angles, facet_coefficients, wve

    mesh, opts, weights = analysis.mesh, analysis.options, analysis.weights
    coefficients = facet_coefficients(len(mesh.faces), *weights.facet_groups(analysis.holes), opts.sigma1)
    n = n or landscape_grid(len(mesh.faces))
    angles = np.linspace(0.0, 180.0, n)
    tx, ty = np.meshgrid(angles, angles)  # [iy, ix]
    dirs = direction_for_angles(tx.ravel(), ty.ravel())
    values = wve(mesh.normals, mesh.areas, coefficients, dirs, opts.layer_thickness, opts.objective)
    return angles, values.reshape(n, n)


def _in_square(build_direction) -> tuple[float, float]:
    """(θx, θy) in [0°, 180°]² of the build direction or of its opposite (the same WVE)."""
    from holeopt.orientation import angles_for_direction

    a = angles_for_direction(build_direction)
    return a.theta_x, a.theta_y


def figure_wve(analysis) -> bytes:
    """Fig. 9: WVE over (θx, θy) ∈ [0°, 180°]², the optimum, the alternatives and the original orientation."""
    angles, values = wve_landscape(analysis)
    o = analysis.orientation
    fig = new_figure(7.6, 6.2)
    ax = fig.add_subplot(1, 1, 1)
    im = ax.imshow(values, origin="lower", extent=(0, 180, 0, 180), cmap="viridis", aspect="equal", interpolation="nearest")
    if np.ptp(values) > 0:
        ax.contour(angles, angles, values, levels=12, colors="white", linewidths=0.4, alpha=0.6)
    cbar = fig.colorbar(im, ax=ax, shrink=0.9)
    cbar.set_label("WVE (mm³)")
    ax.plot([0], [0], marker="s", ms=9, mfc="none", mec="orange", mew=2, ls="none", clip_on=False,
            label=f"original (0°, 0°): {o.wve_original:.4f} mm³")
    best = analysis.optimum if analysis.optimum is not None else o
    square = [_in_square(a.build_direction) for a in best.alternatives]  # u and −u weigh the same: shown in [0°, 180°]²
    star = _in_square(best.build_direction)
    alts = [a for a in square if abs(a[0] - star[0]) > 1e-6 or abs(a[1] - star[1]) > 1e-6]
    if alts:
        ax.plot([a[0] for a in alts], [a[1] for a in alts], marker="o", ms=8, mfc="none", mec="white", mew=1.5,
                ls="none", clip_on=False, label=f"alternatives ({len(alts)}) within tolerance")
    ax.plot([star[0]], [star[1]], marker="*", ms=16, mfc="red", mec="white", mew=1, ls="none", clip_on=False,
            label=f"optimum over every direction ({star[0]:.1f}°, {star[1]:.1f}°): {best.wve:.4f} mm³")
    if analysis.placement is not None and not np.allclose(o.build_direction, best.build_direction):
        chosen = _in_square(o.build_direction)
        ax.plot([chosen[0]], [chosen[1]], marker="D", ms=9, mfc="none", mec="red", mew=2, ls="none", clip_on=False,
                label=f"chosen: {analysis.placement.chosen.label} ({chosen[0]:.1f}°, {chosen[1]:.1f}°): {o.wve:.4f} mm³")
    ax.set_xlabel("θx (°)")
    ax.set_ylabel("θy (°)")
    ax.set_xticks(np.arange(0, 181, 30))
    ax.set_yticks(np.arange(0, 181, 30))
    ax.set_title(f"WVE landscape ({analysis.options.objective}, d = {analysis.options.layer_thickness} mm, "
                 f"σ1 = {analysis.options.sigma1}; {len(angles)}² grid)", fontsize=10)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), fontsize=8, ncol=1, frameon=False)
    fig.subplots_adjust(left=0.1, right=0.95, top=0.93, bottom=0.22)
    return png_bytes(fig)


# ------------------------------------------------------------------------------------------------
# fig. 10: layer heights


def hole_z_ranges(oriented, holes) -> np.ndarray:
    """(H, 2) [z_min, z_max] of each hole's facets in the oriented mesh."""
    out = np.full((len(holes), 2), np.nan)
    for i, h in enumerate(holes):
        facets = np.asarray(h.facets, dtype=np.int64)
        if len(facets):
            z = oriented.vertices[oriented.faces[facets]][..., 2]
            out[i] = z.min(), z.max()
    return out


def _steps(table):
    """(x, y) of a step line: layer height over z."""
    z = np.repeat(np.concatenate([[0.0], table.tops]), 2)[1:-1]
    h = np.repeat(table.heights, 2)
    return z, h


def figure_layers(analysis, cases) -> bytes:
    """Fig. 10: layer height against z for the three cases, the holes' z-ranges (optimal orientation) shaded."""
    holes = analysis.holes
    colours = hole_colours(len(holes))
    ranges = hole_z_ranges(analysis.oriented, holes)
    fig = new_figure(11.0, 4.6)
    ax = fig.add_subplot(1, 1, 1)
    hmax = max(float(c.table.heights.max()) for c in cases)
    for i, (h, (z0, z1)) in enumerate(zip(holes, ranges)):
        if np.isfinite(z0):
            ax.axvspan(z0, z1, color=colours[i], alpha=0.18, lw=0, label=f"{hole_label(h)}: z {z0:.2f}–{z1:.2f} mm")
    for case, colour, style in zip(cases, CASE_COLOURS, (":", "--", "-")):
        z, hh = _steps(case.table)
        ax.plot(z, hh, color=colour, ls=style, lw=1.6 if style == "-" else 1.2, label=f"{case.label}: {case.table.count} layers")
    ax.set_ylim(0, hmax * 1.12)
    ax.set_xlim(0, max(float(c.table.tops[-1]) for c in cases))
    ax.set_xlabel("z (mm, each case in its own orientation; shaded: holes at the optimal orientation)")
    ax.set_ylabel("layer height (mm)")
    ax.axhline(analysis.options.d_min, color="black", lw=0.5, alpha=0.5)
    ax.axhline(analysis.options.d_max, color="black", lw=0.5, alpha=0.5)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    ax.set_title(f"Layer heights (limits {analysis.options.d_min}–{analysis.options.d_max} mm, cusp {analysis.options.cusp} mm)", fontsize=10)
    fig.subplots_adjust(left=0.07, right=0.74, top=0.9, bottom=0.13)
    return png_bytes(fig)


# ------------------------------------------------------------------------------------------------
# fig. 11: cusp heights


def figure_cusp(analysis, cases) -> bytes:
    """Fig. 11: (a) max cusp per layer over all facets for the three cases; (b) per hole, hole-adaptive case."""
    holes = analysis.holes
    colours = hole_colours(len(holes))
    threshold = analysis.options.cusp
    fig = new_figure(11.0, 7.6)
    ax1 = fig.add_subplot(2, 1, 1)
    for case, colour, style in zip(cases, CASE_COLOURS, (":", "--", "-")):
        ax1.plot(case.table.tops, case.cusp_all, color=colour, ls=style, lw=1.2, marker=".", ms=3,
                 label=f"{case.label} (max {float(np.max(case.cusp_all, initial=0.0)):.3f} mm)")
    ax1.axhline(threshold, color="black", ls="-.", lw=1, label=_threshold_label(threshold, analysis.options.d_min))
    ax1.set_ylabel("max cusp height (mm)")
    ax1.set_xlabel("layer top z (mm)")
    ax1.set_title("(a) all facets, three slicing results", fontsize=10)
    ax1.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    ax2 = fig.add_subplot(2, 1, 2)
    adaptive = cases[-1]
    for i, h in enumerate(holes):
        row = adaptive.cusp_holes[i] if len(adaptive.cusp_holes) else np.zeros(0)
        ok = np.isfinite(row)
        if ok.any():
            ax2.plot(adaptive.table.tops[ok], row[ok], color=colours[i], lw=1.2, marker="o", ms=3,
                     label=f"{hole_label(h)} (max {float(row[ok].max()):.3f} mm)")
    ax2.axhline(threshold, color="black", ls="-.", lw=1, label=_threshold_label(threshold, analysis.options.d_min))
    ax2.set_ylim(bottom=0, top=max(threshold * 1.3, float(np.nanmax(adaptive.cusp_holes, initial=0.0)) * 1.1 if len(holes) else threshold * 1.3))
    ax2.set_xlim(ax1.get_xlim())
    ax2.set_ylabel("max cusp height (mm)")
    ax2.set_xlabel("layer top z (mm)")
    ax2.set_title(f"(b) each hole, {adaptive.label}", fontsize=10)
    ax2.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.subplots_adjust(left=0.07, right=0.72, top=0.95, bottom=0.07, hspace=0.35)
    return png_bytes(fig)


# ------------------------------------------------------------------------------------------------
# fig. 14: virtual print sections


@dataclass(frozen=True)
class SectionPlane:
    """A vertical plane {p : p[axis] = value} in machine coordinates; `horizontal` is the in-plane axis."""

    axis: int  # 0: plane x = value (a YZ section), 1: plane y = value (an XZ section)
    value: float

    @property
    def horizontal(self) -> int:
        return 1 - self.axis

    @property
    def name(self) -> str:
        return f"{'YZ' if self.axis == 0 else 'XZ'} section at {'xy'[self.axis]} = {self.value:.2f} mm"


def section_plane(center: np.ndarray, axis: np.ndarray) -> SectionPlane:
    """The vertical plane through `center` that cuts a hole of direction `axis` most nearly square."""
    a = np.abs(np.asarray(axis, dtype=np.float64))
    return SectionPlane(0, float(center[0])) if a[0] > a[1] else SectionPlane(1, float(center[1]))


def mesh_section(vertices: np.ndarray, faces: np.ndarray, plane: SectionPlane) -> np.ndarray:
    """(S, 2, 2) segments (horizontal, z) where the plane cuts the triangles (F, 3) of `vertices` (V, 3)."""
    tri = vertices[faces]  # (F, 3, 3)
    d = tri[..., plane.axis] - plane.value  # (F, 3)
    pos = d > 0
    mixed = pos.any(axis=1) & ~pos.all(axis=1)
    tri, d, pos = tri[mixed], d[mixed], pos[mixed]
    i = np.array([0, 1, 2])
    j = np.array([1, 2, 0])
    crossing = pos[:, i] != pos[:, j]  # (M, 3): exactly two per triangle
    di, dj = d[:, i], d[:, j]
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(crossing, di / (di - dj), 0.0)
    points = tri[:, i] + (tri[:, j] - tri[:, i]) * t[..., None]  # (M, 3, 3)
    picked = points[crossing].reshape(-1, 2, 3)
    return picked[..., [plane.horizontal, 2]]


def printed_section(solid, plane: SectionPlane, span: tuple[float, float]) -> np.ndarray:
    """(K, 4) rectangles [h0, h1, z0, z1]: where each printed layer meets the plane, within `span` of the
    horizontal axis."""
    import shapely

    lo, hi = span
    if plane.axis == 0:
        line = shapely.LineString([(plane.value, lo), (plane.value, hi)])
    else:
        line = shapely.LineString([(lo, plane.value), (hi, plane.value)])
    rects = []
    for region, top, height in zip(solid.regions, solid.tops, solid.heights):
        if region.is_empty:
            continue
        cut = shapely.intersection(region, line)
        if cut.is_empty:
            continue
        parts = shapely.get_parts(cut)
        for part in parts:
            coords = shapely.get_coordinates(part)
            if len(coords) < 2:
                continue
            h = coords[:, plane.horizontal]
            rects.append((h.min(), h.max(), top - height, top))
    return np.array(rects, dtype=np.float64).reshape(-1, 4)


def _draw_section(ax, rects, segments, colour, hole_box=None):
    from matplotlib.collections import LineCollection, PolyCollection

    if len(rects):
        polys = np.stack([rects[:, [0, 0, 1, 1]], rects[:, [2, 3, 3, 2]]], axis=-1)
        layer_key = np.round(rects[:, 3], 4)
        _, idx = np.unique(layer_key, return_inverse=True)
        from matplotlib.colors import to_rgba

        base = np.array(to_rgba(colour))
        light = base.copy()
        light[:3] = 1 - 0.55 * (1 - base[:3])
        fc = np.where((idx % 2 == 0)[:, None], base, light)
        ax.add_collection(PolyCollection(polys, facecolors=fc, edgecolors="none"))
    if len(segments):
        ax.add_collection(LineCollection(segments, colors="black", linewidths=0.9))
    ax.set_aspect("equal")
    if hole_box is not None:
        ax.set_xlim(hole_box[0], hole_box[1])
        ax.set_ylim(hole_box[2], hole_box[3])
    else:
        ax.autoscale_view()


def figure_virtual_print(cases, hole_name: str | None) -> bytes:
    """Fig. 14: the reconstructed prints of the three cases cut by a vertical plane through the most
    important hole (top), and a close-up of that hole (bottom); black: the design."""
    from matplotlib.patches import Patch

    n = len(cases)

    def aspect(boxes):
        return max([(b[3] - b[2]) / max(b[1] - b[0], 1e-9) for b in boxes] or [1.0])

    full = [_extent(c.section.rects, c.section.segments) for c in cases]
    zooms = [c.section.zoom for c in cases if c.section.zoom is not None]
    panel_w = 13.0 / n * 0.8
    h_top = float(np.clip(panel_w * aspect(full), 1.2, 4.6)) + 0.9
    h_zoom = float(np.clip(panel_w * aspect(zooms), 1.2, 4.6)) + 0.9 if zooms else 0.3
    fig = new_figure(13.0, h_top + h_zoom + 0.6)
    grid = fig.add_gridspec(2, n, height_ratios=[h_top, h_zoom])
    for k, (case, colour) in enumerate(zip(cases, CASE_COLOURS)):
        s = case.section
        ax = fig.add_subplot(grid[0, k])
        _draw_section(ax, s.rects, s.segments, colour)
        if s.zoom is not None:
            from matplotlib.patches import Rectangle

            x0, x1, z0, z1 = s.zoom
            ax.add_patch(Rectangle((x0, z0), x1 - x0, z1 - z0, fill=False, ec="orange", lw=1.2, ls="--"))
        ax.set_title(f"{case.label}\n{case.table.count} layers — {s.plane.name}", fontsize=9)
        ax.set_xlabel(f"{'xy'[s.plane.horizontal]} (mm)", fontsize=8)
        ax.set_ylabel("z (mm)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax2 = fig.add_subplot(grid[1, k])
        if s.zoom is not None:
            _draw_section(ax2, s.rects, s.segments, colour, s.zoom)
            ax2.set_title(f"close-up of {hole_name}" + (f": |dev| {s.dev:.3f} mm, VE {s.ve:.3f} mm³" if s.dev is not None else ""), fontsize=9)
        else:
            ax2.set_axis_off()
        ax2.set_xlabel(f"{'xy'[s.plane.horizontal]} (mm)", fontsize=8)
        ax2.set_ylabel("z (mm)", fontsize=8)
        ax2.tick_params(labelsize=7)
    handles = [Patch(facecolor=c, label=case.label) for case, c in zip(cases, CASE_COLOURS)]
    handles.append(Patch(facecolor="white", edgecolor="black", label="design (STL) cut by the same plane"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    total = h_top + h_zoom + 0.6
    fig.subplots_adjust(left=0.05, right=0.98, top=1 - 0.55 / total, bottom=0.75 / total, wspace=0.25, hspace=0.9 / ((h_top + h_zoom) / 2))
    return png_bytes(fig)


def _extent(rects: np.ndarray, segments: np.ndarray) -> tuple[float, float, float, float]:
    """(h0, h1, z0, z1) bounding the printed rectangles and the design segments."""
    h = np.concatenate([rects[:, :2].ravel(), segments[..., 0].ravel()])
    z = np.concatenate([rects[:, 2:].ravel(), segments[..., 1].ravel()])
    if not len(h):
        return (0.0, 1.0, 0.0, 1.0)
    return (float(h.min()), float(h.max()), float(z.min()), float(z.max()))
