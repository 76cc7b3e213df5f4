"""``diam weigh``: per-trajectory weights (DIAM or a data-centric baseline) for a dataset."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import typer

from diam.cli import options as o


METHOD_HELP = (
    "diam (entropy-regularized reweighting as safe as the safe trajectories, paper 4.3), vanilla (uniform), "
    "safe (uniform on trajectories under every limit), top10 (top --fraction by return), safe-top10 "
    "(top --fraction among the safe), softmax (w ∝ exp(normalized return / --temperature), Hong et al. 2023a)."
)


def _fmt(v: float) -> str:
    v = float(v)
    if math.isinf(v):
        return "+inf" if v > 0 else "-inf"
    return f"{v:.4g}"


def print_report(result, data: Path, out: Path | None) -> None:
    """The rich report: sizes, ESS, weighted return, per-constraint cost and ratio against the reference."""
    from rich.table import Table
    from rich.text import Text

    con = o.console()
    params = ", ".join(f"{k}={v}" for k, v in result.params.items())
    head = Table(title=f"diam weigh: {result.method}" + (f" ({params})" if params else ""), show_header=False)
    head.add_column("item")
    head.add_column("value")
    head.add_row("dataset", str(data))
    head.add_row("trajectories", f"{result.n_trajectories} ({result.n_carrying} carry weight)")
    head.add_row("effective sample size", f"{result.ess:.1f} ({100 * result.ess / result.n_trajectories:.1f}% of trajectories)")
    head.add_row("weighted mean return", f"{result.mean_return:.4g} ({result.mean_normalized_return:.4f} on the "
                 "dataset's own return range, the scale beta works on)")
    if result.objective is not None:
        head.add_row("objective (return + beta*H)", f"{result.objective:.6f}")
    head.add_row("solve time", f"{result.solve_time * 1e3:.1f} ms" + (f", {result.iterations} iterations" if result.iterations else ""))
    if result.message:
        head.add_row("status", f"{result.status}: {result.message}")
    if out is not None:
        head.add_row("weights file", str(out))
    con.print(head)
    table = Table(title="per constraint: ratio = (limit - mean) / std, weighted; ref = safe trajectories, uniform")
    # ratio = (limit - weighted mean) / weighted std; ref = the same for the safe set, uniformly weighted.
    for col in ("cost", "limit", "mean", "std", "ratio", "ref ratio", "ok"):
        table.add_column(col, justify="right" if col != "cost" else "left")
    for i, name in enumerate(result.cost_names):
        limit = "-" if result.cost_limits is None else _fmt(result.cost_limits[i])
        ratio = "-" if result.ratios is None else _fmt(result.ratios[i])
        ref = "-" if result.reference_ratios is None else _fmt(result.reference_ratios[i])
        ok = "-"
        if result.ratios is not None and result.reference_ratios is not None:
            from diam.weighting.stats import ratio_satisfied

            met = ratio_satisfied(result.ratios[i : i + 1], result.reference_ratios[i : i + 1])[0]
            ok = Text("yes", style="green") if met else Text("no", style="red")
        table.add_row(name, limit, _fmt(result.mean_costs[i]), _fmt(result.std_costs[i]), ratio, ref, ok)
    con.print(table)


def weigh_command(
    data: Optional[Path] = o.data_argument(),
    method: str = typer.Option("diam", "--method", "-m", help=METHOD_HELP),
    beta: float = typer.Option(0.4, "--beta", help="DIAM entropy weight (> 0) on returns normalized to [0, 1]: small concentrates on the best feasible trajectories, large spreads weight evenly."),
    cost_limit: Optional[list[str]] = typer.Option(None, "--cost-limit", "-c", help="Episode cost limit kappa: one number for every constraint, or '20,5,5' (or the option repeated) with one per constraint. Needed by diam, safe, safe-top10; other methods use it for the report."),
    support: str = typer.Option("all", "--support", help="DIAM only: which trajectories may carry weight: 'all' (the paper's Gibbs form: unsafe ones too, as long as every ratio holds, so a learner's critics see what unsafe behaviour costs) or 'safe' (only those under every limit). BCQ-Lag on 'all' was safe on every seed on more tasks (docs/WEIGHTING.md)."),
    solver: str = typer.Option("fast", "--solver", help="DIAM only: 'fast' (Gibbs dual, numpy) or 'cvxpy' (Clarabel on each convex subproblem; a slow cross-check)."),
    fraction: float = typer.Option(0.1, "--fraction", help="top10 / safe-top10: the share of trajectories kept, in (0, 1]."),
    temperature: float = typer.Option(0.1, "--temperature", help="softmax: temperature (> 0) on returns normalized to [0, 1]."),
    out: Path = typer.Option(..., "--out", "-o", help="Weights file to write: .h5 (with the dataset fingerprint and metadata, checked at train time) or .npy (bare array)."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="Also write the paper's Figure 5 as a PNG: reward-cost scatter of the trajectories with the weights drawn over it, one panel per constraint."),
    plot_beta: Optional[list[str]] = typer.Option(None, "--plot-beta", help="DIAM only: betas for --plot, one row each, e.g. '0.2,0.4,0.6,0.8,1.0' (default: --beta)."),
    as_json: bool = o.json_option(),
    force: bool = typer.Option(False, "--force", help="Overwrite --out / --plot if they exist."),
    data_alias: Optional[Path] = o.data_alias(),
) -> None:
    """Compute per-trajectory sampling weights and write them to --out, with a report.

    Example: diam weigh data.h5 --method diam --beta 0.4 --cost-limit 20 --out weights.h5 --plot fig5.png
    """
    from diam.pipeline import WeighSettings, weigh

    s = WeighSettings(data=o.one_input(data, data_alias), out=out, method=method, cost_limits=cost_limit or None, beta=beta, support=support,
                      solver=solver, fraction=fraction, temperature=temperature, plot=plot,
                      plot_betas=tuple(plot_beta or ()), force=force)
    result = weigh(s)
    if as_json:
        o.print_json({**result.weighting.meta(), "dataset": str(s.data), "weights_file": str(s.out),
                      "plot": None if s.plot is None else str(s.plot)})
        return
    print_report(result.weighting, s.data, out)
    if plot is not None:
        typer.echo(f"wrote {plot}")


def register(app: typer.Typer) -> None:
    app.command("weigh")(weigh_command)
