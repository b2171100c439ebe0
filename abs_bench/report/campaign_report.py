"""report.md of a campaign: the table a person reads first, distance ratio against each axis
for every controller, a heat map over two axes, the worst runs with the command that reproduces
each alone, and the runs that failed or did not stop. Plots need the ``plots`` extra
(matplotlib); without it the report has the tables only."""

from __future__ import annotations

import json
import math
from pathlib import Path

from . import results

try:                                   # the optional [plots] extra
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError:                    # pragma: no cover - exercised without the extra
    plt = None


def _ratio(result: dict) -> float | None:
    value = result.get("distance_ratio")
    return float(value) if isinstance(value, (int, float)) else None


def _label(value) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (list, dict)):
        text = json.dumps(value)
        return text if len(text) <= 40 else f"{text[:37]}..."
    return str(value)


def stats(ratios: list[float | None], bounded: list[bool] | None = None) -> dict:
    """Over every run: mean, share within 1.05; ``max`` leaves out the runs at a named
    physical bound (``bounded``, results.at_physical_bound), counted in ``at_bound``."""
    bounded = bounded or [False] * len(ratios)
    done = [r for r in ratios if r is not None]
    free = [r for r, b in zip(ratios, bounded) if r is not None and not b]
    return {"runs": len(ratios), "not_stopped": len(ratios) - len(done),
            "mean": sum(done) / len(done) if done else None,
            "within_1.05": sum(r <= 1.05 for r in done) / len(ratios) if ratios else None,
            "max": max(free) if free else None, "at_bound": sum(bounded)}


def _fmt(value, spec=".3f") -> str:
    return "n/a" if value is None else format(value, spec)


def write(out: Path, camp, tasks: list, found: dict, source: str) -> Path:
    runs = [(t, found[t.key]) for t in tasks if t.key in found]
    ok = [(t, r) for t, r in runs if r.get("status") == "completed"]
    controllers = list(dict.fromkeys(t.controller for t in tasks))
    lines = [f"# Campaign `{camp.name}`", "",
             f"From `{source}` on base `{camp.base}`: {len(tasks)} runs "
             f"({len(runs)} recorded, {len(runs) - len(ok)} failed). Distance ratio = stopping "
             "distance / the physical limit of the road (1.000 is the best any controller can do).", "",
             "| controller | runs | did not stop | mean ratio | <= 1.05 | worst | at a physical bound |",
             "|---|---|---|---|---|---|---|"]
    for c in controllers:
        mine = [r for t, r in ok if t.controller == c]
        s = stats([_ratio(r) for r in mine], [results.at_physical_bound(r) for r in mine])
        lines.append(f"| {c} | {s['runs']} | {s['not_stopped']} | {_fmt(s['mean'])} | "
                     f"{_fmt(None if s['within_1.05'] is None else 100 * s['within_1.05'], '.0f')} % | "
                     f"{_fmt(s['max'])} | {s['at_bound']} |")
    lines.append("")
    lines += _bounded(out, ok)
    axes = list(camp.axes)
    if plt is not None:
        for axis in axes:
            name = _axis_plot(out, axis, ok, controllers)
            lines += [f"![distance ratio against {axis}]({name})", ""]
        pair = camp.heatmap or axes[:2]
        if len(pair) == 2:
            for c in controllers:
                mine = [(t, r) for t, r in ok if t.controller == c]
                if not mine:                 # every run of it failed: no map (the table says so)
                    continue
                name = _heatmap(out, pair, mine, c)
                lines += [f"![heat map {pair[0]} x {pair[1]}, {c}]({name})", ""]
    else:
        lines += ["(plots skipped: install the `plots` extra)", ""]
    lines += _detection(out, ok)
    stopped = sorted(((t, r) for t, r in ok if _ratio(r) is not None and not results.at_physical_bound(r)),
                     key=lambda tr: -_ratio(tr[1]))
    note = (["The runs at a physical bound are in their own section above.", ""]
            if any(results.at_physical_bound(r) for _, r in ok) else [])
    lines += ["## Worst runs", "", *note, "| ratio | controller | values | reproduce |", "|---|---|---|---|"]
    for t, r in stopped[:10]:
        lines.append(f"| {_ratio(r):.3f} | {t.controller} | {_values(t)} | `{_command(out, t)}` |")
    bad = [(t, r) for t, r in runs if r.get("status") != "completed" or _ratio(r) is None]
    lines += ["", "## Did not stop, or failed", ""]
    if not bad:
        lines.append("None.")
    else:
        lines += ["| what | controller | values | reproduce |", "|---|---|---|---|"]
        for t, r in bad:
            what = (f"failed: {r.get('reason')}" if r.get("status") != "completed"
                    else f"did not stop ({r.get('sim_time_s', 0):.1f} s)")
            lines.append(f"| {what} | {t.controller} | {_values(t)} | `{_command(out, t)}` |")
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def _bounded(out: Path, ok: list) -> list[str]:
    """The runs at a named physical bound (a brake stuck above the tyre's torque), with it."""
    found = [(t, r) for t, r in ok if results.at_physical_bound(r)]
    if not found:
        return []
    lines = ["## At a physical bound", "",
             "A brake stuck above the tyre's torque (result.json `physical_bound`): these runs are "
             "left out of the worst above. Locked: the wheel locked from the moment the brake's floor "
             "exceeded the tyre's peak torque; best: a controller that knew the fault from its onset.", "",
             "| ratio | locked | best | controller | cause | reproduce |", "|---|---|---|---|---|---|"]
    for t, r in sorted(found, key=lambda tr: -_ratio(tr[1])):
        b = r["physical_bound"]
        lines.append(f"| {_ratio(r):.3f} | {b['locked_ratio']:.3f} | {b['best_ratio']:.3f} | {t.controller} | "
                     f"{b['cause']} | `{_command(out, t)}` |")
    return lines + [""]


def _detection(out: Path, ok: list) -> list[str]:
    """Fault detection per target (abs_bench.report.fdi): DTC set, isolation, detection
    times, and the false alarms of the fault-free runs; a plot of detection times."""
    per: dict[str, list[dict]] = {}
    free = alarms = 0
    for _, r in ok:
        fd = r.get("fault_detection")
        if fd is None:
            continue
        if not fd["faults"]:
            free += 1
            alarms += bool(fd["false_alarms"])
        for f in fd["faults"]:
            if f.get("applicable", True) and not f["target"].startswith("bus:"):
                per.setdefault(f["target"], []).append(f)
    if not per and not free:
        return []
    lines = ["## Fault detection", "",
             "DTCs the ECU set (dbc/dtcs.toml) against the injected faults that acted "
             "(docs/diagnostics.md). Detection time: from when the fault acted to testFailed.", "",
             "| target | faults | DTC set | isolated | detection p50 / p95 / max (ms) |", "|---|---|---|---|---|"]
    for target, found in sorted(per.items()):
        times = sorted(f["detection_ms"] for f in found if f["detection_ms"] is not None)
        q = (lambda x: times[min(len(times) - 1, int(x * len(times)))]) if times else None
        spread = f"{q(0.5):.0f} / {q(0.95):.0f} / {times[-1]:.0f}" if times else "-"
        lines.append(f"| {target} | {len(found)} | {sum(f['detected'] for f in found) / len(found):.1%} | "
                     f"{sum(f['isolated'] for f in found) / len(found):.1%} | {spread} |")
    lines += ["", f"Fault-free runs: {free}, {alarms} with a false alarm.", ""]
    if plt is not None and per:
        fig, ax = plt.subplots(figsize=(7, 3.4))
        names = sorted(per)
        for i, target in enumerate(names):
            ys = [f["detection_ms"] for f in per[target] if f["detection_ms"] is not None]
            ax.scatter([i + (k % 7 - 3) * 0.03 for k in range(len(ys))], ys, s=10, alpha=0.6)
        ax.axhline(100.0, color="0.5", lw=0.6, ls="--")
        ax.set_xticks(range(len(names)), names, fontsize=7)
        ax.set(ylabel="detection time (ms)", title="detection time per fault target")
        ax.set_yscale("symlog", linthresh=10.0)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / "detection_time.png", dpi=110)
        plt.close(fig)
        lines += ["![detection time per fault target](detection_time.png)", ""]
    return lines


def _values(task) -> str:
    return ", ".join(f"{a} = {_label(v)}" for a, v in task.values.items()).replace("|", "\\|")


def _command(out: Path, task) -> str:
    return f"abs-sim run {out / 'runs' / task.key / 'scenario.toml'} --controller {task.controller}"


def _axis_plot(out: Path, axis: str, ok: list, controllers: list[str]) -> str:
    labels = list(dict.fromkeys(_label(t.values[axis]) for t, _ in ok))
    fig, ax = plt.subplots(figsize=(7, 3.4))
    for n, c in enumerate(controllers):
        xs, ys, miss = [], [], []
        for t, r in ok:
            if t.controller != c:
                continue
            x = labels.index(_label(t.values[axis])) + (n - (len(controllers) - 1) / 2) * 0.15
            if _ratio(r) is None:
                miss.append(x)
            else:
                xs.append(x)
                ys.append(_ratio(r))
        ax.scatter(xs, ys, s=14, alpha=0.7, label=c)
        if miss:
            ax.scatter(miss, [1.0] * len(miss), marker="x", color="red", s=40,
                       label=f"{c}: did not stop" if n == 0 else None)
    ax.axhline(1.0, color="k", lw=0.6)
    ax.axhline(1.05, color="0.5", lw=0.6, ls="--")
    ax.set_xticks(range(len(labels)), labels, rotation=20 if len(labels) > 4 else 0, fontsize=7)
    ax.set(xlabel=axis, ylabel="stopping distance / limit", title=f"distance ratio against {axis}")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    name = f"ratio_{_slug(axis)}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def _heatmap(out: Path, pair: list[str], ok: list, controller: str) -> str:
    xa, ya = pair
    xl = list(dict.fromkeys(_label(t.values[xa]) for t, _ in ok))
    yl = list(dict.fromkeys(_label(t.values[ya]) for t, _ in ok))
    cells: dict[tuple[int, int], list] = {}
    for t, r in ok:
        cells.setdefault((yl.index(_label(t.values[ya])), xl.index(_label(t.values[xa]))), []).append(_ratio(r))
    grid = [[math.nan] * len(xl) for _ in yl]
    fig, ax = plt.subplots(figsize=(7, 3.8))
    for (i, j), values in cells.items():
        done = [v for v in values if v is not None]
        grid[i][j] = max(done) if len(done) == len(values) else math.nan
    image = ax.imshow(grid, cmap="viridis_r", aspect="auto", vmin=1.0)
    for (i, j), values in cells.items():
        stopped = all(v is not None for v in values)
        dark = stopped and image.norm(grid[i][j]) > 0.55         # light text on dark cells
        ax.text(j, i, f"{grid[i][j]:.3f}" if stopped else "no stop", ha="center", va="center",
                fontsize=6, color="red" if not stopped else "white" if dark else "k")
    fig.colorbar(image, ax=ax, label="worst distance ratio in the cell")
    ax.set_xticks(range(len(xl)), xl, fontsize=7, rotation=20 if len(xl) > 4 else 0)
    ax.set_yticks(range(len(yl)), yl, fontsize=7)
    ax.set(xlabel=xa, ylabel=ya, title=f"{controller}: worst distance ratio")
    fig.tight_layout()
    name = f"heatmap_{_slug(xa)}_{_slug(ya)}_{_slug(controller)}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in text).strip("_")
