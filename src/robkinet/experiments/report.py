"""Writing the tables: JSON (``{"rows": [...]}``, merged by scenario) and Markdown."""

from __future__ import annotations

import json
from pathlib import Path

from ..checkpoint import atomic_write_bytes, atomic_write_json
from ..methods import method_class
from .tuning import point_name

__all__ = ["merge_rows", "table1_markdown", "table2_markdown", "tuning_lines", "write_table"]


def merge_rows(path: Path, rows: list[dict]) -> list[dict]:
    """Rows already in ``path`` for other scenarios, plus ``rows`` (which replace theirs)."""
    scenarios = {r["scenario"] for r in rows}
    old = json.loads(path.read_text())["rows"] if path.exists() else []
    return [r for r in old if r["scenario"] not in scenarios] + rows


def _num(x, fmt="{:.2f}", none="not reached"):
    return none if x is None else fmt.format(x)


def table1_markdown(rows: list[dict]) -> str:
    out = ["| scenario | method | epochs to 98 % DRP (mean; per seed) | paper | factor vs DDPG "
           "| steps | samples | seconds | final DRP (seed 0, at its last epoch) | cap (epochs) "
           "| budget |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        e = r["epochs_to_98_drp"]
        skipped = set(r.get("seeds_skipped", []))
        per = ", ".join("not run" if i in skipped else "—" if x is None else str(x)
                        for i, x in enumerate(e["per_seed"]))
        mean = (_num(e["mean"]) if e["mean"] is not None
                else f"not reached within {r['epochs_cap']}")
        paper = r["paper_epochs"]
        out.append(
            f"| {r['scenario']} | {method_class(r['method']).label} | {mean} ({per}) | "
            f"{'unreachable' if paper is None else paper} | "
            f"{_num(r['factor_vs_ddpg'], '{:.2f}×', '—')} | {_num(r['steps_to_98_drp'], '{:.0f}', '—')} | "
            f"{_num(r['samples_to_98_drp'], '{:.0f}', '—')} | "
            f"{_num(r['seconds_to_98_drp'], '{:.1f}', '—')} | "
            f"{100 * r['final_drp_seed0']:.2f} % | {r['epochs_cap']} | {r['budget']} |")
    return "\n".join(out) + "\n" + tuning_lines(rows)


def table2_markdown(rows: list[dict]) -> str:
    out = ["| scenario | method | accuracy, attempt 1 | accuracy, ≤ 300 attempts | paper | "
           "targets | budget |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        paper = r["paper_accuracy_percent"]
        label = method_class(r["method"]).label
        out.append(f"| {r['scenario']} | {label} | {100 * r['accuracy_at_1']:.2f} % | "
                   f"{100 * r['accuracy_at_300']:.2f} % | {paper} % | {r['n_targets']} | "
                   f"{r['budget']} |")
    return "\n".join(out) + "\n" + tuning_lines(rows)


def tuning_lines(rows: list[dict]) -> str:
    """Below a table: each tuned row's configuration, which winner it is and where it came from
    (rows written before this was recorded are left out)."""
    lines = [f"- {r['scenario']}, {method_class(r['method']).label}: {point_name(t['point'])} "
             f"(winner by {t['selected_by']}; {t['source']})"
             for r in rows if (t := r.get("tuning")) and t.get("point")]
    return "\nConfigurations (tuned fields):\n\n" + "\n".join(lines) + "\n" if lines else ""


def write_table(out: Path, name: str, rows: list[dict], extra: dict | None = None) -> Path:
    """Merge ``rows`` into ``out/<name>.json`` and rewrite ``out/<name>.md``."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.json"
    merged = merge_rows(path, rows)
    atomic_write_json(path, {"rows": merged, **(extra or {})})
    md = table1_markdown(merged) if name == "table1" else table2_markdown(merged)
    atomic_write_bytes(out / f"{name}.md", md.encode())
    return path
