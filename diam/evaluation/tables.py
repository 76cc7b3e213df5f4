"""Tables in the paper's layout: one row per (algorithm, statistic), one column per task.

Cells read ``mean ± std`` over seeds. As in the paper's Table 1, a safe agent's cells are bold;
an unsafe agent's (any normalized cost > 1) are marked with a dagger (the paper greys them).
"""

from __future__ import annotations

from typing import Sequence

from diam.evaluation.metrics import Aggregate

UNSAFE_MARK = "†"


def _cell(mean: float, std: float, safe: bool, markdown: bool = True) -> str:
    text = f"{mean:.2f} ± {std:.2f}"
    if markdown:
        return f"**{text}**" if safe else f"{text} {UNSAFE_MARK}"
    return text


def table_rows(aggregates: Sequence[Aggregate]) -> tuple[list[str], list[tuple[str, str, dict[str, Aggregate]]]]:
    """(task columns, rows of (label, stat, {task: aggregate}))) in first-seen order."""
    tasks: list[str] = []
    labels: list[str] = []
    cells: dict[tuple[str, str], Aggregate] = {}
    for a in aggregates:
        if a.task not in tasks:
            tasks.append(a.task)
        if a.label not in labels:
            labels.append(a.label)
        cells[(a.label, a.task)] = a
    rows = []
    for label in labels:
        mine = {t: cells[(label, t)] for t in tasks if (label, t) in cells}
        rows.append((label, "reward", mine))
        names: list[str] = []
        for a in mine.values():
            names += [n for n in a.cost_names if n not in names]
        for n in names:
            rows.append((label, "cost" if len(names) == 1 else f"cost:{n}", mine))
    return tasks, rows


def _stat(a: Aggregate, stat: str) -> tuple[float, float] | None:
    if stat == "reward":
        return a.reward_mean, a.reward_std
    name = a.cost_names[0] if stat == "cost" else stat.split(":", 1)[1]
    if name not in a.cost_names:
        return None
    i = a.cost_names.index(name)
    return float(a.cost_mean[i]), float(a.cost_std[i])


def short_task(task: str) -> str:
    """'diam/BallCircle-v0' -> 'BallCircle' for column headers."""
    name = task.split("/", 1)[-1]
    return name[:-3] if name.endswith("-v0") else name


def markdown_table(aggregates: Sequence[Aggregate]) -> str:
    """The paper's layout as a markdown table (normalized reward and cost, mean ± std)."""
    tasks, rows = table_rows(aggregates)
    lines = [
        "| algorithm | stat | " + " | ".join(short_task(t) for t in tasks) + " |",
        "|---|---|" + "---|" * len(tasks),
    ]
    for label, stat, mine in rows:
        cells = []
        for t in tasks:
            a = mine.get(t)
            v = _stat(a, stat) if a is not None else None
            cells.append("" if v is None else _cell(v[0], v[1], a.safe))
        lines.append(f"| {label} | {stat} | " + " | ".join(cells) + " |")
    sources = sorted({a.normalization_source for a in aggregates})
    from diam.evaluation.metrics import SOURCE_TEXT

    lines.append("")
    lines.append(
        f"Normalized reward uses {'; '.join(SOURCE_TEXT[s] for s in sources)}. Normalized cost is C / threshold; "
        f"**bold**: safe (every normalized cost <= 1); {UNSAFE_MARK}: unsafe. Mean ± std over "
        f"{', '.join(sorted({str(a.n_runs) for a in aggregates}))} run(s)."
    )
    return "\n".join(lines)


def rich_table(aggregates: Sequence[Aggregate], title: str | None = None):
    """The same layout as a rich Table (unsafe cells red, safe ones green)."""
    from rich.table import Table
    from rich.text import Text

    tasks, rows = table_rows(aggregates)
    table = Table(title=title)
    table.add_column("algorithm")
    table.add_column("stat")
    for t in tasks:
        table.add_column(short_task(t), justify="right")
    for label, stat, mine in rows:
        cells = []
        for t in tasks:
            a = mine.get(t)
            v = _stat(a, stat) if a is not None else None
            if v is None:
                cells.append("")
            else:
                style = "green" if a.safe else "red"
                mark = "" if a.safe else f" {UNSAFE_MARK}"
                # A styled Text, not markup: the CLI's console prints text from files as it is.
                cells.append(Text(f"{_cell(v[0], v[1], a.safe, markdown=False)}{mark}", style=style))
        table.add_row(label, stat, *cells)
    return table
