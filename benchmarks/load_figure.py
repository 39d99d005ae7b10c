"""The load benchmark's results as one figure: answers per second and p50 / p95 / p99
latency until an answer is acknowledged (all answers, and each session's last one) per
configuration, from ``benchmarks/results/load-*.json`` (written by
``benchmarks/load.py``).

    python benchmarks/load_figure.py          # writes docs/load.png
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from uupl.plotting import pyplot

ROOT = Path(__file__).resolve().parents[1]

#: The configurations in the figure; one with repeats (``-1``, ``-2``, ...) is shown by
#: its run with the median p99.
ORDER = ("load-sqlite-1w", "load-postgresql-2w", "load-postgresql-2w-compete1",
         "load-postgresql-2w-compete2", "load-postgresql-2w-kill", "load-sqlite-1w-nowait",
         "load-postgresql-2w-nowait")


def median_run(results: Path, name: str) -> dict[str, Any] | None:
    """The run of configuration ``name`` (its repeats' median by p99), if there is one."""
    paths = sorted(results.glob(f"{name}-[0-9].json")) or [results / f"{name}.json"]
    runs = sorted((json.loads(p.read_text()) for p in paths if p.is_file()),
                  key=lambda r: r["p99_ms"])
    return runs[len(runs) // 2] if runs else None


def label(r: dict[str, Any]) -> str:
    store = "SQLite" if r["store"] == "sqlite" else "PostgreSQL"
    lines = [store, f"{r['workers']} worker{'s' if r['workers'] > 1 else ''}"]
    if r["kill_worker"]:
        lines.append("one killed")
    if r.get("compete"):
        lines.append(f"+{r['compete']} busy proc.")
    lines.append("1-3 s wait" if r["wait"] else "no wait")
    return "\n".join(lines)


def main() -> int:
    results = ROOT / "benchmarks" / "results"
    runs = [r for r in (median_run(results, n) for n in ORDER) if r is not None]
    if not runs:
        raise SystemExit("no load results: run benchmarks/load.py first")
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(15, 4.8), constrained_layout=True)
    x = range(len(runs))
    ax1.bar(x, [r["answers_per_s"] for r in runs], color="#4c72b0")
    ax1.set_xticks(list(x), [label(r) for r in runs], fontsize=8)
    ax1.set_ylabel("answers per second")
    ax1.set_title(f"{runs[0]['participants']} participants at once, whole flow, 2 cores")
    width = 0.2
    keys = (("p50_ms", "p50"), ("p95_ms", "p95"), ("p99_ms", "p99"), ("last_p99_ms",
                                                                     "last answer p99"))
    for k, (key, name) in enumerate(keys):
        ax2.bar([i + (k - 1.5) * width for i in x], [r[key] for r in runs], width, label=name)
    ax2.set_yscale("log")
    ax2.axhline(300, color="k", lw=0.8, ls="--")
    ax2.text(len(runs) - 0.5, 330, "target p99 (with the wait)", ha="right", fontsize=8)
    ax2.set_xticks(list(x), [label(r) for r in runs], fontsize=8)
    ax2.set_ylabel("latency per answer (ms)")
    ax2.legend(fontsize=8, loc="upper left")
    out = ROOT / "docs" / "load.png"
    fig.savefig(out, dpi=100)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
