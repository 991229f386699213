"""`tcr plan ZONE.toml`: lay out a work zone's cones from its standard, print every number with
the rule it came from, and optionally draw it (SVG, hand-written; or PNG, matplotlib), write it
as JSON, or write the placement and recovery scenarios it makes.

The drawing is in the road frame, straightened (s along the road, d across it) with the lateral
scale stretched so that lanes stay visible next to a zone hundreds of metres long; the caption
says by how much.
"""

from __future__ import annotations

import argparse
import html
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.console import Parser, error, json_written, report_written, table
from fleet.errors import TcrError
from fleet.standards import M_PER_FT
from fleet.workzone import Layout, layout_scenarios, load_zone, plan_zone, scenario_toml

PROG = "tcr plan"
_UNIT = {"mph": "mph", "kmh": "km/h"}
_NO_MATPLOTLIB = "--png needs matplotlib: pip install 'tcr-fleet[plot]' (or draw with --svg)"


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description="Lay out a work zone's cones from a standard (MUTCD, GB 5768, custom).")
    p.add_argument("zone", help="a work-zone file (TOML), e.g. deploy/zones/i-55mph-right-lane.toml")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--svg", metavar="OUT.svg", help="draw the road, lanes, zones and cones as SVG")
    out.add_argument("--png", metavar="OUT.png", help="the same drawing as PNG (needs matplotlib)")
    p.add_argument("--json", metavar="OUT", help="write the layout as JSON ('-' for stdout)")
    p.add_argument("--scenarios", metavar="DIR", help="write <zone>-place.toml and <zone>-recover.toml (for tcr sim / tcr place)")
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.png:
            require_matplotlib()
        layout = plan_zone(load_zone(args.zone))
        scenarios = layout_scenarios(layout) if args.scenarios else None
        if args.json != "-":
            print(render(layout))
        written: list[Path] = []
        if args.svg:
            written.append(_write_text(Path(args.svg), svg(layout)))
        if args.png:
            written.append(write_png(layout, Path(args.png)))
        if scenarios is not None:
            folder = Path(args.scenarios)
            for sc in scenarios:
                written.append(_write_text(folder / f"{sc.name}.toml", scenario_toml(sc)))
        if args.json:
            written += json_written(args.json, layout.to_dict())
    except (TcrError, OSError) as err:
        return error(PROG, str(err))
    return report_written(written)


# --- the table ----------------------------------------------------------------------------------


def _length(value_m: float, unit: str) -> str:
    if unit == "ft":
        return f"{value_m / M_PER_FT:.4g} ft ({value_m:.4g} m)"
    return f"{value_m:.4g} m"


def render(layout: Layout) -> str:
    """The layout as text: one row per number, with the rule it came from."""
    z, unit, k = layout.zone, layout.display_unit, layout.scale
    scaled = k != 1.0
    head = ["zone", "quantity", "full size"] + (["model"] if scaled else []) + ["rule"]
    rows: list[list[Any]] = []

    def row(zone: str, quantity: str, value: str, model_m: float | None, rule: str) -> None:
        rows.append([zone, quantity, value] + ([None if model_m is None else f"{model_m:.4g} m"] if scaled else []) + [rule])

    signs = iter(layout.signs)
    for p in layout.parts:
        row(p.name, "length", _length(p.length.value, unit), p.length.value * k, p.length.rule)
        if p.kind == "signs":
            for g in signs:
                row("", g.label, _length(g.position.value, unit) + " upstream", g.position.value * k, g.position.rule)
        if p.kind in ("taper", "tangent") and p.max_spacing is not None:
            row("", "max spacing", _length(p.max_spacing.value, unit), p.max_spacing.value * k, p.max_spacing.rule)
            if p.spacing_m is not None:
                row("", "spacing", _length(p.spacing_m, unit), p.spacing_m * k, f"length / {p.intervals} interval" + ("s" if p.intervals != 1 else ""))
            row("", "cones", str(p.cones), None, p.cone_rule)
    lc = layout.leader_cone
    lines = [
        f"{z.name}: {layout.standard}, {z.speed_limit:g} {_UNIT[z.speed_unit]}, {z.closure.kind} closure on the {z.closure.side}"
        + (f", scale {k:g}" if scaled else ""),
        table(head, rows),
        f"robots needed {layout.robots_needed} (one per cone, shared ends counted once), {layout.robots_available} available;"
        f" leader {lc.robot_id} (cone {lc.index}, the last of the downstream taper)",
        f"closest cones {layout.min_spacing_m:.3g} m apart (model), robot footprint {layout.footprint_m:.3g} m"
        " (2 x radius + margin)",
    ]
    lines += [f"note: {n}" for n in layout.notes]
    return "\n".join(lines)


# --- the drawing --------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Shape:
    """A drawing primitive in road-frame model metres (s, d); sizes in px."""

    kind: str  # "poly" (closed, filled), "line", "circle", "text"
    points: tuple[tuple[float, float], ...]
    fill: str = "none"
    stroke: str = "none"
    width: float = 1.0
    dash: str = ""
    radius: float = 0.0
    text: str = ""
    size: float = 11.0
    anchor: str = "middle"  # start, middle, end
    dy: float = 0.0  # text offset in px, down positive


_ZONE_COLOURS = ("#d9e7f5", "#fde0c5", "#fff4b3", "#f9c6c6", "#d5f0d5", "#e6dcf2")


def scene(layout: Layout) -> tuple[list[_Shape], tuple[float, float, float, float]]:
    """The shapes of the drawing and its extent (s0, s1, d0, d1), model metres."""
    k = layout.scale
    edges = [e * k for e in layout.lane_edges_m]
    right, left = edges[0] - layout.shoulder_m[0] * k, edges[-1] + layout.shoulder_m[1] * k
    s_marks = [c.s_m for c in layout.cones] + [s for _, s, _ in layout.staging_sd]
    s_marks += [max(0.0, g.s_m) * k for g in layout.signs]
    s_marks += [p.start_m * k for p in layout.parts] + [p.end_m * k for p in layout.parts]
    road_len = layout.centreline.length_m * k
    s0 = max(0.0, min(s_marks))
    s1 = min(road_len, max(s_marks))
    pad = 0.03 * (s1 - s0)
    s0, s1 = max(0.0, s0 - pad), min(road_len, s1 + pad)
    out: list[_Shape] = []
    # shoulders, lanes
    out.append(_Shape("poly", ((s0, right), (s1, right), (s1, edges[0]), (s0, edges[0])), fill="#c8c8c8"))
    out.append(_Shape("poly", ((s0, edges[-1]), (s1, edges[-1]), (s1, left), (s0, left)), fill="#c8c8c8"))
    out.append(_Shape("poly", ((s0, edges[0]), (s1, edges[0]), (s1, edges[-1]), (s0, edges[-1])), fill="#6b6b6b"))
    # the closed strip: taper, tangent, downstream taper
    coned = [p for p in layout.parts if p.kind in ("taper", "tangent")]
    outer, inner = (d * k for d in layout.closed_m)
    a, b = coned[0].start_m * k, coned[0].end_m * k
    c_, d_ = coned[-1].start_m * k, coned[-1].end_m * k
    out.append(_Shape("poly", ((a, outer), (b, inner), (c_, inner), (d_, outer)), fill="#f2a65a", stroke="#c0661e", width=1.0))
    # lane lines (dashed) and edge lines
    for i, e in enumerate(edges):
        edge = i in (0, len(edges) - 1)
        out.append(_Shape("line", ((s0, e), (s1, e)), stroke="white", width=2.0 if edge else 1.5, dash="" if edge else "12 10"))
    # zone bands above the road, with their names and lengths
    top = left + 0.25 * (left - right)
    band = 0.12 * (left - right)
    unit = layout.display_unit
    for i, p in enumerate(layout.parts):
        ps, pe = max(s0, p.start_m * k), min(s1, p.end_m * k)
        if pe <= ps:
            continue
        colour = _ZONE_COLOURS[i % len(_ZONE_COLOURS)]
        out.append(_Shape("poly", ((ps, top), (pe, top), (pe, top + band), (ps, top + band)), fill=colour, stroke="#555555", width=0.5))
        label = p.name if p.kind == "signs" else f"{p.name}: {_length(p.length.value, unit).split(' (')[0]}"
        if p.kind in ("taper", "tangent"):
            label += f", {p.cones} cones"
        mid, anchor = (ps + pe) / 2.0, "middle"
        if mid - s0 < 0.08 * (s1 - s0):
            mid, anchor = ps, "start"
        elif s1 - mid < 0.15 * (s1 - s0):
            mid, anchor = pe, "end"
        out.append(_Shape("text", ((mid, top + band),), text=label, size=10.0, anchor=anchor, dy=-4.0 - 13.0 * (i % 3)))
    # signs at the roadside
    sign_d = right if layout.zone.closure.side == "right" else left
    for g in layout.signs:
        s_ = max(0.0, g.s_m) * k
        out.append(_Shape("circle", ((s_, sign_d),), fill="#ffd400", stroke="black", radius=5.0))
        out.append(_Shape("text", ((s_, sign_d),), text=g.label, size=9.0, dy=16.0 if sign_d == right else -9.0))
    # staging column and cones
    for rid, s_, d_ in layout.staging_sd:
        out.append(_Shape("circle", ((s_, d_),), fill="#9aa7b8", stroke="#3c4654", radius=3.5))
    for c in layout.cones:
        out.append(_Shape("circle", ((c.s_m, c.d_m),), fill="#ff7a00", stroke="black", radius=4.0))
    lc = layout.leader_cone
    out.append(_Shape("text", ((lc.s_m, lc.d_m),), text=f"{lc.robot_id} (leader)", size=9.0, anchor="start", dy=14.0))
    first = layout.cones[0]
    out.append(_Shape("text", ((first.s_m, first.d_m),), text=first.robot_id, size=9.0, anchor="end", dy=14.0))
    if layout.staging_sd:
        rid, s_, d_ = layout.staging_sd[-1]
        out.append(_Shape("text", ((s_, d_),), text="staging column", size=9.0, anchor="end", dy=-8.0))
    return out, (s0, s1, right - 0.6 * (left - right), top + band + 0.9 * (left - right))


def _frame(extent: tuple[float, float, float, float], width_px: float, height_px: float):
    s0, s1, d0, d1 = extent
    kx = width_px / (s1 - s0)
    ky = height_px / (d1 - d0)
    return (lambda s, d: ((s - s0) * kx, (d1 - d) * ky)), ky / kx


def svg(layout: Layout, width_px: float = 1600.0, height_px: float = 340.0) -> str:
    """The drawing as an SVG document (text)."""
    shapes, extent = scene(layout)
    xy, stretch = _frame(extent, width_px, height_px)
    caption = _caption(layout, stretch)
    H = height_px + 40.0
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width_px:.0f}" height="{H:.0f}" '
        f'viewBox="0 0 {width_px:.0f} {H:.0f}" font-family="sans-serif">',
        f'<rect x="0" y="0" width="{width_px:.0f}" height="{H:.0f}" fill="white"/>',
    ]
    for sh in shapes:
        pts = [xy(s, d) for s, d in sh.points]
        dash = f' stroke-dasharray="{sh.dash}"' if sh.dash else ""
        if sh.kind == "poly":
            p = " ".join(f"{x:.1f},{y:.1f}" for x, y in pts)
            parts.append(f'<polygon points="{p}" fill="{sh.fill}" stroke="{sh.stroke}" stroke-width="{sh.width}"{dash}/>')
        elif sh.kind == "line":
            p = " ".join(f"{x:.1f},{y:.1f}" for x, y in pts)
            parts.append(f'<polyline points="{p}" fill="none" stroke="{sh.stroke}" stroke-width="{sh.width}"{dash}/>')
        elif sh.kind == "circle":
            x, y = pts[0]
            parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="{sh.radius}" fill="{sh.fill}" stroke="{sh.stroke}" stroke-width="1"/>')
        elif sh.kind == "text":
            x, y = pts[0]
            parts.append(
                f'<text x="{x:.1f}" y="{y + sh.dy:.1f}" font-size="{sh.size}" text-anchor="{sh.anchor}">{html.escape(sh.text)}</text>'
            )
    parts.append(f'<text x="8" y="{H - 12:.0f}" font-size="12">{html.escape(caption)}</text>')
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def _caption(layout: Layout, stretch: float) -> str:
    z = layout.zone
    return (
        f"{z.name}: {layout.standard}, {z.speed_limit:g} {_UNIT[z.speed_unit]}, {layout.robots_needed} cones"
        f" (orange), staging column (grey), signs (yellow); road frame straightened, model metres"
        f" (scale {layout.scale:g}), lateral scale x{stretch:.3g}"
    )


def require_matplotlib() -> None:
    """TcrError (one line) unless matplotlib's Agg canvas imports."""
    try:
        import matplotlib.backends.backend_agg  # noqa: F401
        import matplotlib.figure  # noqa: F401
    except ImportError as err:
        raise TcrError(_NO_MATPLOTLIB) from err


def write_png(layout: Layout, path: Path, width_in: float = 16.0, height_in: float = 3.8, dpi: int = 100) -> Path:
    """The drawing as PNG (matplotlib, Agg canvas; no pyplot state), written atomically."""
    require_matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon

    shapes, (s0, s1, d0, d1) = scene(layout)
    fig = Figure(figsize=(width_in, height_in), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.01, 0.1, 0.98, 0.88))
    ax.set_xlim(s0, s1)
    ax.set_ylim(d0, d1)
    ax.set_axis_off()
    for sh in shapes:
        if sh.kind == "poly":
            ax.add_patch(Polygon(sh.points, closed=True, facecolor=sh.fill, edgecolor=None if sh.stroke == "none" else sh.stroke, linewidth=sh.width))
        elif sh.kind == "line":
            xs, ys = zip(*sh.points)
            ax.plot(xs, ys, color=sh.stroke, linewidth=sh.width, linestyle=(0, (6, 5)) if sh.dash else "-")
        elif sh.kind == "circle":
            (s, d), = sh.points
            ax.plot([s], [d], "o", markersize=2 * sh.radius * 72 / dpi * 1.4, markerfacecolor=sh.fill, markeredgecolor=sh.stroke)
        elif sh.kind == "text":
            (s, d), = sh.points
            ax.annotate(sh.text, (s, d), xytext=(0, -sh.dy * 72 / dpi), textcoords="offset points", fontsize=sh.size * 0.8,
                        ha={"start": "left", "middle": "center", "end": "right"}[sh.anchor], va="center")
    stretch = (height_in * 0.88 / (d1 - d0)) / (width_in * 0.98 / (s1 - s0))
    fig.text(0.01, 0.03, _caption(layout, stretch), fontsize=9)
    return _atomic(path, lambda fh: fig.savefig(fh, format="png"), binary=True)


def _write_text(path: Path, text: str) -> Path:
    return _atomic(path, lambda fh: fh.write(text), binary=False)


def _atomic(path: Path, write: Any, binary: bool) -> Path:
    """Write through a temporary file and rename, so nothing is ever half-written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb" if binary else "w") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


__all__ = ["build_parser", "main", "render", "scene", "svg", "write_png", "require_matplotlib"]
