"""summary.png of a run: speed and reference, currents, voltages or gates, ISR timing."""
from __future__ import annotations

from collections.abc import Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402

CURRENTS = (("i_a", "i_b", "i_c"), ("i_d", "i_q"))
BUCKETS = 2_000  # a line of a longer run is drawn as the min and max of this many spans (2 a pixel)
_CHUNK_BUCKETS = 4096  # spans read at a time from a bus run's columns


class _PlotView(Mapping):
    """The signals as summary.png draws them: each row up to 2 BUCKETS rows; beyond, the
    smallest and largest value of each of BUCKETS spans of rows (the envelope a line of
    that many points shows at the figure's resolution, 10 kHz chopping included), `t`
    the first and last time of each span. A signal is read when drawn, a chunk at a
    time (a bus run's columns): the memory is that of the figure, not of the run."""

    def __init__(self, signals):
        self.signals = signals
        self.n = len(signals["t"]) if "t" in signals else 0
        self.step = 1 if self.n <= 2 * BUCKETS else -(-self.n // BUCKETS)
        self._cache = {}

    def __getitem__(self, name):
        if name not in self._cache:
            self._cache[name] = self._view(name, self.signals[name])
        return self._cache[name]

    def __contains__(self, name):
        return name in self.signals

    def __iter__(self):
        return iter(self.signals)

    def __len__(self):
        return len(self.signals)

    def _view(self, name, values):
        step, n = self.step, self.n
        if step == 1:
            return np.asarray(values)
        out = []
        span = step * _CHUNK_BUCKETS
        for a in range(0, n, span):
            chunk = np.asarray(values[a:min(n, a + span)], dtype=np.float64)
            whole = len(chunk) // step * step
            parts = [chunk[:whole].reshape(-1, step)] if whole else []
            if whole < len(chunk):
                parts.append(chunk[whole:].reshape(1, -1))
            for block in parts:
                if name == "t":
                    pair = np.column_stack([block[:, 0], block[:, -1]])
                else:
                    pair = np.column_stack([block.min(axis=1), block.max(axis=1)])
                out.append(pair.ravel())
        return np.concatenate(out) if out else np.zeros(0)


def plot_view(signals) -> Mapping:
    """The signals to plot (see _PlotView)."""
    return _PlotView(signals)


def trace(ax, view: _PlotView, name: str, color: str, scale: float = 1.0, *, ls="-", lw=1.0,
          alpha=1.0, label=None) -> None:
    """Draw signal `name` of `view`: a line, or for a decimated view the band between the
    smallest and largest value of each span, outlined. Agg strokes a zigzag line of a
    chopped current over the whole band at every pixel column (0.7 s for three currents
    of a 10 s run, on the 2-core machine); it fills the same band as one polygon in some
    30 ms, and the picture is the same."""
    t, y = view["t"], view[name] * scale
    if view.step == 1:
        ax.plot(t, y, color=color, ls=ls, lw=lw, alpha=alpha, label=label)
        return
    ax.fill_between((t[0::2] + t[1::2]) / 2, y[0::2], y[1::2], facecolor=color, edgecolor=color,
                    ls=ls, lw=lw, alpha=alpha)
    ax.plot([], [], color=color, ls=ls, lw=lw, alpha=alpha, label=label)  # the legend's line


def legend(ax) -> None:
    """The axes' legend when something on them is labelled (a run that failed before its
    first tick has nothing to plot, and matplotlib would warn about an empty legend)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8)


def mark_faults(axes, faults, tick: float, t_end: float) -> None:
    """Shade each injected fault's active span (a line for a one-tick fault), labelled."""
    for n, f in enumerate(faults):
        if f.get("started_tick") is None:
            continue
        t0 = f["started_tick"] * tick
        t1 = t_end if f.get("ended_tick") is None else f["ended_tick"] * tick
        for i, ax in enumerate(axes):
            label = f"fault: {f['kind']}" if i == 0 else None
            if t1 - t0 > 2 * tick:
                ax.axvspan(t0, t1, color="red", alpha=0.08, label=label)
            else:
                ax.axvline(t0, color="red", lw=0.8, ls=":", label=label)
        axes[0].annotate(f["kind"], (t0, 1.0), xycoords=("data", "axes fraction"), fontsize=7,
                         color="red", rotation=90, va="top", ha="right")
    if any(f.get("started_tick") is not None for f in faults):
        legend(axes[0])


def summary_plot(result, report: dict, path) -> None:
    s = plot_view(result.signals)
    sc = result.scenario
    mode = sc.section("reference")["mode"]
    # fixed margins: the constrained layout's solver took 0.3 s of a 1.2 s figure
    fig, axes = plt.subplots(4, 1, figsize=(10, 11))
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.05, top=0.95, hspace=0.28)
    fig.suptitle(f"{sc.name}: {sc.description}  [{result.transport}]", fontsize=10)
    t = s.get("t", np.zeros(0))

    ax = axes[0]
    if mode == "speed":
        lines = (("ref", "k", "--", 1, 1.0, "reference"), ("w_M", "C0", "-", 1, 1.0, "w_M (plant, true)"),
                 ("fw_w_M_est", "C1", "-", 0.8, 0.7, "firmware estimate"))
        scale = 1.0
        ax.set_ylabel("speed [rad/s]")
    else:
        lines = (("ref", "k", "--", 1, 1.0, "reference"),
                 ("theta_M", "C0", "-", 1, 1.0, "theta_M (plant, true)"))
        scale = 180.0 / np.pi
        ax.set_ylabel("angle [deg]")
    for name, color, ls, lw, alpha, label in lines:
        if name in s:  # a run that failed early may have recorded no rows
            trace(ax, s, name, color, scale, ls=ls, lw=lw, alpha=alpha, label=label)
    legend(ax)
    ax.grid(alpha=0.3)

    ax = axes[1]
    for names in CURRENTS:
        if all(n in s for n in names):
            for i, n in enumerate(names):
                trace(ax, s, n, f"C{i}", lw=0.7, label=n)
            break
    ax.set_ylabel("current [A]")
    legend(ax)
    ax.grid(alpha=0.3)

    ax = axes[2]
    for i, n in enumerate(("u_a", "u_b", "u_c")):
        if n in s:
            trace(ax, s, n, f"C{i}", lw=0.5, label=f"{n} (tick mean)")
    ax.set_ylabel("phase voltage [V]")
    ax.set_xlabel("t [s]")
    legend(ax)
    ax.grid(alpha=0.3)

    mark_faults(axes[:3], report.get("faults", []), sc.tick, t[-1] if len(t) else 0.0)

    ax = axes[3]
    for n, isr in enumerate(report["isr_timing"]["isrs"]):
        h = isr["histogram"]
        if h["counts"]:
            color = f"C{n}"
            ax.step(np.asarray(h["bin_lower_ns"]) / 1e3, h["counts"], where="post", color=color,
                    label=f"{isr['name']}: p99 {isr['p99_ns'] / 1e3:.2f} us, "
                          f"max {isr['max_ns'] / 1e3:.1f} us (tick {isr['worst_tick']}), "
                          f"budget {isr['budget_ns'] / 1e3:.0f} us, overruns {isr['overruns']}")
            ax.axvline(isr["budget_ns"] / 1e3, color=color, ls="--", lw=0.8)  # its budget
            ax.axvline(isr["p99_ns"] / 1e3, color=color, ls=":", lw=0.8)  # its p99
    ax.set_xscale("log")
    ax.set_yscale("log")
    # decades only, labelled in plain numbers: the minor ticks and the mathtext labels of
    # a log axis took 0.3 s of the figure's 0.9 s
    ax.minorticks_off()
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _pos: f"{v:g}"))
    overhead = report["isr_timing"].get("measurement_overhead") or {}
    ax.set_xlabel("ISR execution time on the host [us] (dashed: budget, dotted: p99; "
                  f"clock read {overhead.get('mean_ns', float('nan')):.0f} ns included)")
    ax.set_ylabel("calls")
    legend(ax)
    ax.grid(alpha=0.3)
    fig.savefig(path, dpi=90)
    plt.close(fig)
