"""``report.html``: one self-contained page (tables inline, figures referenced beside it)."""

from __future__ import annotations

import html
from pathlib import Path

COLUMNS = (
    ("scenario", "scenario", None), ("seed", "seed", None), ("outcome", "outcome", None),
    ("t_pga", "t_PGA [s]", 2), ("min_d_lane", "min d_Lane [m]", 3),
    ("max_abs_jerk", "max |jerk| [m/s³]", 2), ("p95_abs_jerk", "p95 |jerk| [m/s³]", 2),
    ("max_abs_a", "max |a| [m/s²]", 2), ("max_lat_acc", "max a⊥ [m/s²]", 2),
    ("min_gap", "min gap [m]", 2), ("min_ttc", "min TTC [s]", 2),
    ("stop_time", "stop at line [s]", 1), ("emergency_cycles", "emergency cycles", None),
    ("p_risk_decision", "p_risk at decision", 3), ("plan_p50_ms", "plan p50 [ms]", 2),
    ("plan_p99_ms", "plan p99 [ms]", 2), ("real_time_factor", "real-time factor", 1),
)  # fmt: skip
SUMMARY_COLUMNS = (
    ("scenario", "scenario", None), ("episodes", "episodes", None), ("merged", "merged", None),
    ("collisions", "collisions", None), ("t_pga_mean", "t_PGA mean [s]", 2),
    ("t_pga_spread", "t_PGA spread [s]", 2), ("min_d_lane", "min d_Lane [m]", 3),
    ("max_abs_jerk", "max |jerk| [m/s³]", 2), ("min_gap", "min gap [m]", 2),
    ("stop_time_mean", "mean stop at line [s]", 1), ("plan_p99_ms", "plan p99 [ms]", 2),
)  # fmt: skip
FIGURES = (
    ("st", "Route position over time per scenario (paper Figs. 4–6)"),
    ("t_pga", "Arrival time at the PGA"),
    ("d_lane", "Lane keeping, d_Lane over s (paper Fig. 3)"),
    ("vaj", "Speed, acceleration and jerk (paper Fig. 7)"),
    ("animation", "Bird's-eye view of one episode"),
)


def _cell(value, digits) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if digits is not None and isinstance(value, int | float):
        return f"{value:.{digits}f}"
    return html.escape(str(value))


def _table(rows: list[dict], columns) -> str:
    head = "".join(f"<th>{html.escape(label)}</th>" for _, label, _ in columns)
    body = "".join(
        "<tr>" + "".join(f"<td>{_cell(r.get(k), d)}</td>" for k, _, d in columns) + "</tr>"
        for r in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def write_report(
    out_dir: Path, rows: list[dict], scenarios: list[dict], files: dict, run: dict | None = None
) -> Path:
    """Write ``out_dir/report.html`` and return its path; ``run``: the run's metadata
    (:func:`cavplan.studies.metadata.run_metadata`), shown at the end."""
    figs = "".join(
        f"<figure><img src='{html.escape(files[key].name)}' alt='{html.escape(cap)}'>"
        f"<figcaption>{html.escape(cap)}</figcaption></figure>"
        for key, cap in FIGURES
        if key in files
    )
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>cavplan simulate — report</title>
<style>
body {{ font-family: sans-serif; margin: 1.5em; max-width: 1400px; }}
table {{ border-collapse: collapse; font-size: 0.8em; margin-bottom: 1.5em; }}
th, td {{ border: 1px solid #ccc; padding: 2px 6px; text-align: right; }}
th {{ background: #f0f0f0; }}
td:first-child, th:first-child {{ text-align: left; }}
figure {{ display: inline-block; margin: 0.5em; vertical-align: top; }}
img {{ max-width: 900px; border: 1px solid #ddd; }}
</style></head><body>
<h1>cavplan closed-loop simulation</h1>
<p>Occluded yield junction, {len(rows)} episodes. Metrics as defined in
<code>cavplan.metrics.episode</code>; the data is in <code>summary.json</code>.</p>
<h2>Per scenario</h2>
{_table(scenarios, SUMMARY_COLUMNS)}
<h2>Figures</h2>
{figs}
<h2>Episodes</h2>
{_table(rows, COLUMNS)}
{_run_section(run)}
</body></html>
"""
    path = out_dir / "report.html"
    path.write_text(page, encoding="utf-8")
    return path


def _run_section(run: dict | None) -> str:
    """The run's metadata as a two-column table (nothing without it)."""
    if not run:
        return ""
    flat = []
    for k, v in run.items():
        if isinstance(v, dict):
            flat += [(f"{k}.{kk}", vv) for kk, vv in v.items()]
        else:
            flat.append((k, v))
    body = "".join(f"<tr><td>{html.escape(str(k))}</td><td>{html.escape(str(v))}</td></tr>"
                   for k, v in flat)  # fmt: skip
    return f"<h2>Run</h2>\n<table>{body}</table>"
