"""Reproduce Figs. 5-10 of Loria, Espinosa-Perez and Chumacero (SRM speed-sensorless PI2D)
as PNG files from runs of the srm-loria (unsaturated) and srm-loria-100v scenarios.

    python tools/srm_figures.py --out figures/srm
    python tools/srm_figures.py --model switching --flux saturating --out figures/srm-sw
    python tools/srm_figures.py --unsat runs/a/signals.npz --sat runs/b/signals.npz --out f

Without --unsat/--sat the two scenarios are run with the in-process runner (about a second
each); with them, the `signals.npz` of `hil run SCENARIO --out DIR` runs are plotted.
Written: srm-fig5_currents_unsat.png, srm-fig6_voltages_unsat.png, srm-fig7_currents_100v.png,
srm-fig8_voltages_100v.png, srm-fig9_speed_unsat.png, srm-fig10_speed_100v.png. Currents are the plant's
true phase currents with the firmware's references (and a zoom on one commutation), the
voltages are the plant's applied phase voltages (mean over each 100 us period), the speed
is the plant's true w_M against the reference. A tool for people: imports hil and
matplotlib, nothing imports it.
"""
from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

PHASES = ("a", "b", "c")
COLOURS = ("tab:blue", "tab:red", "tab:green")
ZOOM = (1.500, 1.512)  # [s] a window at 100 rad/s under load: about 1.5 electrical periods


def run_scenario(name: str, model: str, flux: str) -> dict:
    from hil.nodes.inprocess import run
    from hil.scenario import load_scenario
    scenario = load_scenario(name, [f"converter.model={model}", f"motor.flux_model={flux}"])
    return run(scenario, record_frames=False).signals


def load_npz(path: str) -> dict:
    with np.load(path) as data:
        signals = {k: data[k] for k in data.files}
    for key in ("t", "w_M", "ref", "i_a", "u_a", "fw_i_ref_a"):
        if key not in signals:
            raise SystemExit(f"{path}: no signal {key!r} (is it the signals.npz of an srm-pi2d run?)")
    return signals


def currents_figure(s: dict, title: str, path: pathlib.Path) -> None:
    import matplotlib.pyplot as plt
    t = s["t"]
    fig, (ax, zoom) = plt.subplots(2, 1, figsize=(8, 6.5), gridspec_kw={"height_ratios": [3, 2]})
    for p, c in zip(PHASES, COLOURS):
        ax.plot(t, s[f"i_{p}"], color=c, lw=0.5, label=f"$i_{p}$")
    ax.set(xlabel="time [s]", ylabel="current [A]", title=title, xlim=(t[0], t[-1]))
    ax.axvspan(*ZOOM, color="0.85")
    ax.legend(loc="upper left", ncol=3)
    window = (t >= ZOOM[0]) & (t <= ZOOM[1])
    for p, c in zip(PHASES, COLOURS):
        zoom.plot(t[window] * 1e3, s[f"i_{p}"][window], color=c, lw=1.0, label=f"$i_{p}$")
        zoom.step(t[window] * 1e3, s[f"fw_i_ref_{p}"][window], color=c, lw=0.8, ls="--",
                  where="post", label=f"$i^*_{p}$")
    zoom.set(xlabel="time [ms]", ylabel="current [A]",
             title=f"zoom on the commutation ({ZOOM[0]:.3f}-{ZOOM[1]:.3f} s): solid i, dashed i*")
    zoom.legend(loc="upper right", ncol=6, fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def voltages_figure(s: dict, title: str, path: pathlib.Path) -> None:
    import matplotlib.pyplot as plt
    t = s["t"]
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
    for ax, p, c in zip(axes, PHASES, COLOURS):
        ax.plot(t, s[f"u_{p}"], color=c, lw=0.4)
        ax.set_ylabel(f"$u_{p}$ [V]")
    axes[0].set_title(title)
    axes[-1].set(xlabel="time [s]", xlim=(t[0], t[-1]))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def speed_figure(s: dict, title: str, path: pathlib.Path) -> None:
    import matplotlib.pyplot as plt
    t = s["t"]
    fig, (ax, err) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    ax.plot(t, s["ref"], "k--", lw=1.0, label=r"$\omega^*$")
    ax.plot(t, s["w_M"], color="tab:blue", lw=1.0, label=r"$\omega$ (plant)")
    ax.set(ylabel="speed [rad/s]", title=title)
    ax.legend(loc="lower right")
    err.plot(t, s["w_M"] - s["ref"], color="tab:red", lw=0.6)
    err.set(xlabel="time [s]", ylabel=r"$\omega - \omega^*$ [rad/s]", xlim=(t[0], t[-1]))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="srm-figures", help="output directory")
    parser.add_argument("--model", default="average", choices=("average", "switching"))
    parser.add_argument("--flux", default="linear", choices=("linear", "saturating"))
    parser.add_argument("--unsat", help="signals.npz of an srm-loria run (instead of running it)")
    parser.add_argument("--sat", help="signals.npz of an srm-loria-100v run (instead of running it)")
    args = parser.parse_args(argv)

    import matplotlib
    matplotlib.use("Agg")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    variant = f"{args.model} converter, {args.flux} flux"
    runs = {
        "unsat": load_npz(args.unsat) if args.unsat else run_scenario("srm-loria", args.model, args.flux),
        "100v": load_npz(args.sat) if args.sat else run_scenario("srm-loria-100v", args.model, args.flux),
    }
    labels = {"unsat": "unsaturated controls", "100v": "saturated controls (at 100 V)"}
    numbers = {"unsat": (5, 6, 9), "100v": (7, 8, 10)}
    for key, s in runs.items():
        f_i, f_u, f_w = numbers[key]
        currents_figure(s, f"Fig. {f_i}: {labels[key]}: stator currents and references ({variant})",
                        out / f"srm-fig{f_i}_currents_{key}.png")
        voltages_figure(s, f"Fig. {f_u}: {labels[key]}: input voltages ({variant})",
                        out / f"srm-fig{f_u}_voltages_{key}.png")
        speed_figure(s, f"Fig. {f_w}: {labels[key]}: velocity tracking ({variant})",
                     out / f"srm-fig{f_w}_speed_{key}.png")
    for path in sorted(out.glob("srm-fig*.png")):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
