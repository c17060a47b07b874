"""A PNG of chosen signals of a trace (hil/tracetools): `hil trace plot`.

Signals are named `Frame.signal` as in the DBC (`PlantSample.adc_ia`, `DriveStatus.speed`);
each gets its own panel against the trace time [s] from the first frame, with its DBC
unit. Decoding goes through `decode.decode_trace`, so frames not in the DBC or of the
wrong length are skipped there.
"""
from __future__ import annotations

from pathlib import Path

from hil.errors import ScenarioError
from hil.tracetools.compare import dbc_signals
from hil.tracetools.decode import decode_trace
from hil.tracetools.load import Trace
from hil.wire.dbc import database


def parse_signals(names) -> list[tuple[str, str]]:
    """`Frame.signal` names -> (frame, signal), checked against the DBC."""
    signals = dbc_signals()
    out = []
    for text in names:
        frame, dot, signal = text.partition(".")
        if not dot or frame not in signals or signal not in signals[frame]:
            known = "; ".join(f"{f}: {', '.join(s)}" for f, s in signals.items())
            raise ScenarioError(f"--signal: {text!r} is not FRAME.SIGNAL of the DBC ({known})")
        out.append((frame, signal))
    if not out:
        raise ScenarioError("--signal: name at least one FRAME.SIGNAL to plot")
    return out


def plot_trace(trace: Trace, names, path) -> int:
    """Write the PNG; returns the number of points drawn."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    chosen = parse_signals(names)
    decoded = decode_trace(trace, sorted({f for f, _ in chosen}))
    fig, axes = plt.subplots(len(chosen), 1, sharex=True, squeeze=False,
                             figsize=(9, 2.2 * len(chosen) + 0.8))
    points = 0
    for ax, (frame, signal) in zip(axes[:, 0], chosen):
        cols = decoded.columns.get(frame, {})
        t, y = cols.get("t", []), cols.get(signal, [])
        unit = database().get_message_by_name(frame).get_signal_by_name(signal).unit or ""
        ax.plot(t, y, lw=0.8, drawstyle="steps-post")
        ax.set_ylabel(f"{frame}.{signal}" + (f"\n[{unit}]" if unit else ""), fontsize=8)
        ax.grid(True, alpha=0.3)
        points += len(y)
    axes[-1, 0].set_xlabel("trace time [s]")
    fig.suptitle(Path(trace.path).name, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return points
