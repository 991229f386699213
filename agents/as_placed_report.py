"""Writes the as-placed report of a placement (fleet/as_placed.py): a CSV with one row per cone,
a short Markdown page with the table and a drawing (SVG) of planned and achieved positions.
Every file is written atomically, so an interrupted supervisor leaves no half report."""

from __future__ import annotations

import csv
import io
import math
import time
from pathlib import Path

from agents.console import write_text_atomic
from fleet.as_placed import PlacementWatch

COLUMNS = ["cone", "robot_id", "role", "planned_x_m", "planned_y_m", "achieved_x_m", "achieved_y_m", "deviation_m", "settled_s", "fix_quality"]


def write_report(w: PlacementWatch, out_dir: Path, stem: str | None = None) -> dict[str, Path]:
    stem = stem or f"as-placed-{w.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    rows = w.rows()
    buf = io.StringIO()
    wr = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    wr.writeheader()
    for r in rows:
        wr.writerow({k: "" if v is None else v for k, v in r.items()})
    csv_path = write_text_atomic(out_dir / f"{stem}.csv", buf.getvalue())
    svg_path = write_text_atomic(out_dir / f"{stem}.svg", draw_svg(w))
    md_path = write_text_atomic(out_dir / f"{stem}.md", markdown(w, svg_path.name))
    return {"csv": csv_path, "svg": svg_path, "md": md_path}


def markdown(w: PlacementWatch, svg_name: str) -> str:
    rows = w.rows()
    devs = [r["deviation_m"] for r in rows if r["deviation_m"] is not None]
    worst = max(devs) if devs else None
    done = "complete" if w.completed_s is not None else "NOT complete"
    lines = [
        f"# As placed: {w.name}",
        "",
        f"Placement {done}" + (f" after {w.completed_s:.1f} s" if w.completed_s is not None else "")
        + f"; {len(rows)} cones; tolerance {w.tol_m:.3f} m (held {w.hold_s:g} s); "
        + (f"worst deviation {worst:.3f} m." if worst is not None else "no positions received."),
        "",
        f"![layout]({svg_name})",
        "",
        "| cone | robot | role | planned x, y (m) | achieved x, y (m) | deviation (m) | settled (s) | fix |",
        "|---:|---|---|---|---|---:|---:|---|",
    ]
    for r in rows:
        ach = "-" if r["achieved_x_m"] is None else f"{r['achieved_x_m']:.3f}, {r['achieved_y_m']:.3f}"
        dev = "-" if r["deviation_m"] is None else f"{r['deviation_m']:.3f}"
        st = "-" if r["settled_s"] is None else f"{r['settled_s']:.1f}"
        lines.append(
            f"| {r['cone']} | {r['robot_id']} | {r['role']} | {r['planned_x_m']:.3f}, {r['planned_y_m']:.3f} | {ach} | {dev} | {st} | {r['fix_quality'] or '-'} |"
        )
    return "\n".join(lines) + "\n"


def draw_svg(w: PlacementWatch, width_px: int = 800) -> str:
    """Planned cones (open circles, the tolerance to scale) and achieved positions (dots)."""
    pts = [c.planned for c in w.cones.values()] + [c.achieved for c in w.cones.values() if c.achieved]
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    pad = 1.0
    x0, x1, y0, y1 = min(xs) - pad, max(xs) + pad, min(ys) - pad, max(ys) + pad
    scale = width_px / max(x1 - x0, 1e-6)
    h = max(120, int(math.ceil((y1 - y0) * scale)))

    def px(x: float, y: float) -> tuple[float, float]:
        return (x - x0) * scale, h - (y - y0) * scale  # y up

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width_px}" height="{h}" viewBox="0 0 {width_px} {h}">',
           '<rect width="100%" height="100%" fill="white"/>']
    for c in w.cones.values():
        cx, cy = px(*c.planned)
        out.append(f'<circle cx="{cx:.1f}" cy="{cy:.1f}" r="{max(2.0, w.tol_m * scale):.1f}" fill="none" stroke="#e8590c" stroke-width="1.5"/>')
        out.append(f'<text x="{cx + 6:.1f}" y="{cy - 6:.1f}" font-size="11" font-family="sans-serif">{c.robot_id}</text>')
        if c.achieved is not None:
            ax, ay = px(*c.achieved)
            out.append(f'<circle cx="{ax:.1f}" cy="{ay:.1f}" r="2.5" fill="#1c7ed6"/>')
    out.append(f'<text x="8" y="16" font-size="12" font-family="sans-serif">planned (orange, radius = {w.tol_m:g} m tolerance) and achieved (blue); 1 m = {scale:.0f} px</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"
