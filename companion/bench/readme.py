"""The README's benchmark table, generated from a results JSON.

Only `scripts/bench` rewrites the README, and only the block between the two markers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from companion.bench.results import format_value

START = "<!-- bench:start -->"
END = "<!-- bench:end -->"


def render_table(results: dict[str, Any]) -> str:
    m = results.get("machine", {})
    lines = [
        f"Measured {m.get('date_utc', '?')} on {m.get('cpu_model', '?')} "
        f"({m.get('cores', '?')} cores), Python {m.get('python', '?')}, numpy {m.get('numpy', '?')}"
        f"{', commit ' + m['git_commit'] if m.get('git_commit') else ''}"
        f"{' plus uncommitted edits in ' + str(len(m['uncommitted_paths'])) + ' files' if m.get('uncommitted_paths') else ''}, with "
        f"`{results.get('command', 'scripts/bench')}`"
        f"{' (QUICK smoke run: not representative)' if results.get('quick') else ''}; "
        f"load average at start {m.get('load_average_1_5_15', ['?'])[0]} (a shared machine: timings "
        "are judged on CPU time, wall time shown beside). "
        "Medians over repeats unless the target names a percentile; full percentiles in "
        "`bench/results.json`.",
        "",
        "| Benchmark | Measured | Target | Result |",
        "|---|---|---|---|",
    ]
    for name, bench in results.get("benchmarks", {}).items():
        targets = bench.get("targets", [])
        if not targets and bench.get("status") != "ok":
            lines.append(f"| {name} | not measured | | {bench.get('status')}: {_cell(bench.get('reason', ''))} |")
        for t in targets:
            measured = format_value(t.get("measured"), t.get("unit", ""))
            if t.get("measured") is not None and t.get("statistic") not in ("median", "value"):
                measured = f"{measured} ({t['statistic']})"
            threshold = format_value(t["threshold"], t.get("unit", ""))
            lines.append(f"| {_cell(t['label'])} | {measured} | {t['op']} {threshold} | {_cell(t['verdict'])} |")
        for row in bench.get("info_rows", []):
            lines.append(f"| {_cell(row['label'])} | {_cell(row['measured'])} | (no target) | |")
    return "\n".join(lines)


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def rewrite_readme(readme: Path, table: str) -> bool:
    """Replace the block between the markers; returns False (README untouched) if absent."""
    text = readme.read_text()
    i, j = text.find(START), text.find(END)
    if i < 0 or j < i:
        return False
    new = text[: i + len(START)] + "\n" + table.rstrip() + "\n" + text[j:]
    if new != text:
        readme.write_text(new)
    return True
