"""Collect a sweep: every run's ``metrics.json`` and overrides -> one CSV and plots.

``mvmocap aggregate SWEEP_DIR [--metric KEY ...] [--param KEY]`` reads every run under
SWEEP_DIR (Hydra multirun layout: ``N/metrics.json`` and ``N/.hydra/overrides.yaml``),
writes ``SWEEP_DIR/aggregate.csv`` (one row per run: the overrides, ``complete`` from
the run's ``run.json``, then every metric; a ``null`` metric reads as NaN) and one PNG
per requested metric against the swept parameter. Each incomplete run is named in a
warning line.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from framework.errors import DataError


def _parse_value(text: str):
    try:
        return float(text)
    except ValueError:
        return text


def collect(sweep_dir: Path) -> tuple[list[dict], list[str]]:
    """Rows {"run": dir, override: value, ..., metric: value, ...}, and the override keys."""
    rows, override_keys = [], {}
    for metrics_file in sorted(sweep_dir.rglob("metrics.json")):
        run = metrics_file.parent
        row: dict = {"run": str(run.relative_to(sweep_dir))}
        ov = run / ".hydra" / "overrides.yaml"
        if ov.is_file():
            from omegaconf import OmegaConf

            for item in OmegaConf.load(ov):
                key, _, value = str(item).lstrip("+").partition("=")
                row[key] = _parse_value(value)
                override_keys[key] = None
        from framework.pipeline import incomplete_warning, read_run_info

        info = read_run_info(run)
        row["complete"] = bool(info.get("complete", True)) if info is not None else True
        if not row["complete"]:
            print(incomplete_warning(run, info), file=sys.stderr)
        metrics = json.loads(metrics_file.read_text())
        row.update({k: math.nan if v is None else v for k, v in metrics.items()})
        rows.append(row)
    if not rows:
        raise DataError(f"no metrics.json under {sweep_dir}; pass the directory of a "
                        "finished sweep (e.g. multirun/DATE/TIME)")
    return rows, list(override_keys)


def swept_keys(rows: list[dict], override_keys: list[str]) -> list[str]:
    """Override keys whose value differs between runs."""
    return [k for k in override_keys if len({repr(r.get(k)) for r in rows}) > 1]


def write_csv(rows: list[dict], path: Path) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, restval="")
        w.writeheader()
        w.writerows(rows)


def plot(rows: list[dict], param: str, metric: str, path: Path,
         group: str | None = None) -> None:
    """metric against param (one line per value of ``group``), PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5), dpi=120)
    groups = sorted({repr(r.get(group)) for r in rows}) if group else [None]
    for g in groups:
        sel = [r for r in rows if group is None or repr(r.get(group)) == g]
        sel = [r for r in sel if isinstance(r.get(metric), float)]
        sel.sort(key=lambda r: r[param] if isinstance(r[param], float) else str(r[param]))
        xs = [r[param] for r in sel]
        ax.plot(range(len(xs)) if not all(isinstance(x, float) for x in xs) else xs,
                [r[metric] for r in sel], "o-", label=f"{group}={g.strip(chr(39))}" if g else None)
        if not all(isinstance(x, float) for x in xs):
            ax.set_xticks(range(len(xs)), [str(x) for x in xs], rotation=30)
    xs_all = [r[param] for r in rows if isinstance(r.get(param), float)]
    if xs_all and min(xs_all) > 0 and max(xs_all) / min(xs_all) >= 100:
        ax.set_xscale("log")
    ax.set_xlabel(param)
    ax.set_ylabel(metric)
    ax.grid(alpha=0.3)
    if group:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: Sequence[str]) -> int:
    ap = argparse.ArgumentParser(prog="mvmocap aggregate", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sweep_dir", type=Path)
    ap.add_argument("--metric", action="append", default=None,
                    help="metric key to plot (repeatable); default: every non-time metric")
    ap.add_argument("--param", default=None, help="swept parameter for the x axis "
                    "(default: the first swept override)")
    args = ap.parse_args(list(argv))
    if not args.sweep_dir.is_dir():
        raise DataError(f"sweep directory {args.sweep_dir} does not exist")
    rows, override_keys = collect(args.sweep_dir)
    out_csv = args.sweep_dir / "aggregate.csv"
    write_csv(rows, out_csv)
    print(f"wrote {out_csv} ({len(rows)} runs)")
    swept = swept_keys(rows, override_keys)
    param = args.param or (swept[0] if swept else None)
    if param is None:
        print("no swept parameter found: nothing to plot")
        return 0
    if all(param not in r for r in rows):
        raise DataError(f"parameter {param!r} is not in the sweep's overrides; "
                        f"swept: {', '.join(swept) or '(none)'}")
    group = next((k for k in swept if k != param), None)
    metrics = args.metric or sorted(
        k for k in rows[0] if k not in override_keys and k not in ("run", "frames", "complete")
        and not k.startswith("time_ms.") and isinstance(rows[0][k], float))
    for m in metrics:
        if all(m not in r for r in rows):
            raise DataError(f"metric {m!r} is in no run's metrics.json")
        png = args.sweep_dir / f"{m}_vs_{param.replace('/', '_')}.png"
        plot(rows, param, m, png, group)
        print(f"wrote {png}")
    return 0
