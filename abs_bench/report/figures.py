"""PNG figures like the paper's Figs. 6-10, from the trace.csv files of SMC and AFTSMC runs."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

STYLE = {"smc": dict(color="tab:red", ls="--", label="SMC"),
         "aftsmc": dict(color="tab:blue", ls="-", label="AFTSMC")}


def _onsets(ax, faults: list[dict]) -> None:
    for n, fault in enumerate(faults):
        ax.axvline(fault["start_s"], color="0.4", lw=0.8, ls=":")
        label = f"{fault['target'].replace('_', ' ')} {fault['value']:+g}"
        ax.annotate(label, (fault["start_s"], 1.0 - 0.07 * (n + 1)), xycoords=("data", "axes fraction"),
                    fontsize=7, color="0.3", xytext=(3, 0), textcoords="offset points")


def _finish(fig, ax, faults: list[dict], ylabel: str, title: str, path: Path, **axes) -> Path:
    """Fault onsets, labels with units, legend, grid; write the PNG."""
    _onsets(ax, faults)
    ax.set(xlabel="time (s)", ylabel=ylabel, title=title, **axes)
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def slip_figure(traces: dict[str, dict], faults: list[dict], setpoint: float | None, title: str,
                path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for kind, tr in traces.items():
        ax.plot(tr["t_s"], tr["slip"], lw=1.1, **STYLE[kind])
    if setpoint is not None:                 # None: adaptive, the ECU's own target
        ax.axhline(setpoint, color="k", lw=0.7, label=f"set-point {setpoint:g}")
    return _finish(fig, ax, faults, "slip ratio (-)", title, path, ylim=(-0.05, 1.0))


def speed_figure(traces: dict[str, dict], faults: list[dict], R_m: float, title: str,
                 path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for kind, tr in traces.items():
        style = STYLE[kind]
        ax.plot(tr["t_s"], tr["V_mps"], color=style["color"], ls="-", lw=1.1,
                label=f"{style['label']} vehicle speed V")
        ax.plot(tr["t_s"], [w * R_m for w in tr["omega_radps"]], color=style["color"], ls=":",
                lw=1.1, label=f"{style['label']} wheel speed omega R")
    return _finish(fig, ax, faults, "speed (m/s)", title, path)


def torque_figure(traces: dict[str, dict], faults: list[dict], title: str, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for kind, tr in traces.items():
        style = STYLE[kind]
        total = [a + b for a, b in zip(tr["T_m_nm"], tr["T_h_nm"])]
        ax.plot(tr["t_s"], total, color=style["color"], ls="-", lw=1.2,
                label=f"{style['label']} T_b = T_m + T_h")
        ax.plot(tr["t_s"], tr["T_m_nm"], color=style["color"], ls=":", lw=0.9,
                label=f"{style['label']} motor T_m")
    return _finish(fig, ax, faults, "braking torque (N m)", title, path)
