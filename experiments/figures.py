"""The figures of the robot experiments, drawn like the paper's Figs. 3 and 6-10 (PNG, 100 dpi).

Each function draws one figure from recorded runs (:class:`~.robot_runs.RunRecord`) and returns
the path it wrote. Joint figures show seed 0 (the lowest seed present); the convergence figure
shows medians and quartiles over every seed. Matplotlib runs on the Agg backend.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller import atomic
from controller.metrics import iteration_metrics
from experiments.robot_runs import RunRecord

__all__ = [
    "DPI",
    "draw_all",
    "draw_cartesian",
    "draw_convergence",
    "draw_gmr",
    "draw_input",
    "draw_joints",
]

FloatArray = NDArray[np.float64]

DPI = 100
SHOWN_ITERATIONS = (1, 2, 5, 10, 20, 40)
"""Iterations drawn in the joint and input figures (those that exist)."""
COMPARED = ("mfailc", "mfailc_paper_gain", "uchailc-paper", "uchailc", "noilc")
"""Variants side by side in the joint, input and Cartesian figures (those that exist)."""
FALLBACK_COLOURS = ("tab:brown", "tab:pink", "tab:gray", "tab:olive", "black")
COLOURS = {
    "uchailc": "tab:red",
    "mfailc": "tab:blue",
    "mfailc_paper_gain": "tab:cyan",
    "uchailc-paper": "tab:orange",
    "noilc": "tab:green",
    "mfailc_paper_gain_posture": "tab:cyan",
    "uchailc_paper_posture": "tab:orange",
}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    """Write the figure as a 256-colour PNG (a third of the size of a true-colour one)."""
    from PIL import Image

    fig.set_dpi(DPI)
    fig.canvas.draw()
    image = Image.fromarray(np.asarray(fig.canvas.buffer_rgba())).convert("RGB")
    palette = image.quantize(colors=256)
    atomic.write_with(path, lambda target: palette.save(target, "PNG", optimize=True))
    _pyplot().close(fig)
    return path


def _first_seed(records: Sequence[RunRecord], trajectory: str, variant: str) -> RunRecord | None:
    matching = [r for r in records if r.trajectory == trajectory and r.variant == variant]
    return min(matching, key=lambda r: r.seed) if matching else None


def _iteration_colours(count: int) -> Any:
    return _pyplot().cm.viridis(np.linspace(0.0, 0.9, count))


def draw_joints(records: Sequence[RunRecord], trajectory: str, path: Path, title: str) -> Path:
    """Joint angles at several iterations against the desired ones (the paper's Figs. 7, 10)."""
    plt = _pyplot()
    shown = [v for v in COMPARED if _first_seed(records, trajectory, v) is not None]
    fig, axes = plt.subplots(7, len(shown), figsize=(4.0 * len(shown), 11.0), squeeze=False)
    for column, variant in enumerate(shown):
        record = _first_seed(records, trajectory, variant)
        assert record is not None
        t = np.arange(record.y_d.shape[0]) / 30.0
        ks = [k for k in SHOWN_ITERATIONS if k <= record.completed]
        colours = _iteration_colours(len(ks))
        for joint in range(7):
            ax = axes[joint, column]
            ax.plot(t, np.rad2deg(record.y_d[:, joint]), color="black", lw=1.6, label="desired")
            for k, colour in zip(ks, colours, strict=True):
                ax.plot(
                    t,
                    np.rad2deg(record.y[k - 1, :, joint]),
                    color=colour,
                    lw=0.9,
                    ls="--",
                    label=f"k = {k}",
                )
            ax.set_ylabel(f"A{joint + 1} [deg]", fontsize=8)
            ax.tick_params(labelsize=7)
            if joint == 0:
                ax.set_title(f"{variant} (seed {record.seed})", fontsize=9)
        axes[-1, column].set_xlabel("t [s]", fontsize=8)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0.0, 0.03, 1.0, 1.0))
    return _save(fig, path)


def draw_input(records: Sequence[RunRecord], trajectory: str, joint: int, path: Path) -> Path:
    """The input of one joint over iterations (the paper's Fig. 8).

    Top: the input u_k; bottom: what the law has learned on top of the desired angle, u_k - y_d,
    which the top row cannot resolve once the input is close to y_d.
    """
    plt = _pyplot()
    shown = [v for v in COMPARED if _first_seed(records, trajectory, v) is not None]
    fig, axes = plt.subplots(
        2, len(shown), figsize=(4.0 * len(shown), 5.6), squeeze=False, sharex=True
    )
    for column, variant in enumerate(shown):
        record = _first_seed(records, trajectory, variant)
        assert record is not None
        t = np.arange(record.y_d.shape[0]) / 30.0
        desired = record.y_d[:, joint]
        ks = [k for k in SHOWN_ITERATIONS if k <= record.completed]
        for k, colour in zip(ks, _iteration_colours(len(ks)), strict=True):
            u = record.u[k - 1, :, joint]
            axes[0, column].plot(t, np.rad2deg(u), color=colour, lw=0.9, label=f"k = {k}")
            if k > 1 or variant.endswith("improved"):
                axes[1, column].plot(t, np.rad2deg(u - desired), color=colour, lw=0.8)
        axes[0, column].plot(t, np.rad2deg(desired), color="black", lw=0.8, ls=":", label="y_d")
        axes[0, column].set_title(f"{variant} (seed {record.seed})", fontsize=9)
        axes[1, column].set_xlabel("t [s]", fontsize=8)
        for row in range(2):
            axes[row, column].tick_params(labelsize=7)
            axes[row, column].grid(True, alpha=0.3)
    axes[0, 0].set_ylabel(f"u of A{joint + 1} [deg]", fontsize=8)
    axes[1, 0].set_ylabel(f"u - y_d of A{joint + 1} [deg]", fontsize=8)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=7)
    fig.suptitle(f"{trajectory}: control input of joint {joint + 1} over iterations", fontsize=10)
    fig.tight_layout(rect=(0.0, 0.05, 1.0, 1.0))
    return _save(fig, path)


def _flange_positions(q: FloatArray) -> FloatArray:
    from kstpy.kinematics import forward_kinematics
    from kstpy.models import load_model

    model = load_model()
    return np.array([forward_kinematics(model, sample)[:3, 3] for sample in q])


def draw_cartesian(records: Sequence[RunRecord], trajectory: str, path: Path) -> Path:
    """The flange path of the last iteration against the desired one (the paper's Fig. 9).

    Left: the path seen from above (x, y, mm). Right: the distance of the flange from its
    desired position over time (mm), which the left view cannot resolve.
    """
    plt = _pyplot()
    shown = [
        r
        for r in (_first_seed(records, trajectory, v) for v in COMPARED)
        if r is not None and r.completed
    ]
    fig, (top, error) = plt.subplots(1, 2, figsize=(10.0, 4.2))
    desired = _flange_positions(shown[0].y_d) * 1e3 if shown else np.zeros((0, 3))
    if shown:
        top.plot(desired[:, 0], desired[:, 1], color="black", lw=2.0, label="desired")
    for record in shown:
        actual = _flange_positions(record.y[-1]) * 1e3
        colour = COLOURS.get(record.variant)
        label = f"{record.variant}, k = {record.completed}"
        top.plot(actual[:, 0], actual[:, 1], color=colour, lw=0.8, ls="--", label=label)
        t = np.arange(actual.shape[0]) / 30.0
        distance = np.linalg.norm(actual - desired, axis=1)
        error.semilogy(t, np.maximum(distance, 1e-4), color=colour, lw=0.8, label=label)
    top.set_xlabel("x [mm]")
    top.set_ylabel("y [mm]")
    top.set_aspect("equal", adjustable="datalim")
    top.legend(fontsize=7)
    top.set_title("flange path, seen from above", fontsize=9)
    error.set_xlabel("t [s]")
    error.set_ylabel("|p - p_d| [mm]")
    error.set_title("flange position error, last iteration", fontsize=9)
    error.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"{trajectory}: Cartesian path of the last iteration (seed 0)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _worst_per_iteration(
    records: Sequence[RunRecord], rate_floor: float
) -> tuple[FloatArray, FloatArray]:
    """Per seed and iteration, the worst joint's rate and max |e| [deg]: (S, K) each."""
    completed = min(r.completed for r in records)
    rates = np.empty((len(records), completed))
    errors = np.empty((len(records), completed))
    for i, record in enumerate(records):
        for k in range(completed):
            m = iteration_metrics(record.y[k], record.y_d, rate_floor=rate_floor)
            rates[i, k] = m.max_error_rate.max()
            errors[i, k] = np.rad2deg(m.max_abs_error_rad.max())
    return rates, errors


def draw_convergence(
    records: Sequence[RunRecord],
    trajectories: Sequence[str],
    rate_floor: float,
    floors: Mapping[str, tuple[float, float]],
    path: Path,
) -> Path:
    """Worst joint's max |e| and rate per iteration, every variant (the paper's Fig. 6).

    Lines are medians over seeds, bands the quartiles; ``floors`` maps a trajectory to its
    fixed-input floor (worst joint's rate, max |e| in deg), drawn dotted.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(2, len(trajectories), figsize=(5.5 * len(trajectories), 7.0))
    axes = np.asarray(axes).reshape(2, len(trajectories))
    for column, trajectory in enumerate(trajectories):
        present = {r.variant for r in records if r.trajectory == trajectory}
        ordered = [v for v in COLOURS if v in present] + sorted(present - set(COLOURS))
        for index, variant in enumerate(ordered):
            colour = COLOURS.get(variant, FALLBACK_COLOURS[index % len(FALLBACK_COLOURS)])
            group = [r for r in records if r.trajectory == trajectory and r.variant == variant]
            if min(r.completed for r in group) == 0:
                continue
            rates, errors = _worst_per_iteration(group, rate_floor)
            k = np.arange(1, rates.shape[1] + 1)
            for row, values in enumerate((errors, rates)):
                ax = axes[row, column]
                low, mid, high = np.percentile(values, [25, 50, 75], axis=0)
                style = "--" if "no_compensation" in variant else "-"
                ax.semilogy(k, mid, color=colour, lw=1.2, ls=style, label=variant)
                ax.fill_between(k, low, high, color=colour, alpha=0.15)
        axes[0, column].axhline(0.5, color="black", lw=0.8, ls="--", label="0.5 deg")
        axes[1, column].axhline(0.01, color="black", lw=0.8, ls="--", label="r = 0.01")
        if trajectory in floors:
            floor_rate, floor_deg = floors[trajectory]
            axes[0, column].axhline(floor_deg, color="grey", lw=1.0, ls=":", label="floor")
            axes[1, column].axhline(floor_rate, color="grey", lw=1.0, ls=":", label="floor")
        axes[0, column].set_title(f"{trajectory}", fontsize=10)
        axes[0, column].set_ylabel("worst joint max |e| [deg]")
        axes[1, column].set_ylabel(f"worst joint r, eq. (46), floor {rate_floor:g} rad")
        axes[1, column].set_xlabel("iteration k")
        for row in range(2):
            axes[row, column].grid(True, which="both", alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=5, fontsize=7)
    fig.suptitle("Maximum tracking error per iteration (median and quartiles over seeds)")
    fig.tight_layout(rect=(0.0, 0.07, 1.0, 1.0))
    return _save(fig, path)


def draw_gmr(path: Path) -> Path:
    """The drinking task's demonstrations and their GMR mean with 2 sigma (the paper's Fig. 3)."""
    from controller.trajectories.library import build

    learned = build("drinking").learned
    assert learned is not None
    plt = _pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(11.0, 5.6), sharex=True)
    names = ("alpha [deg]", "beta [deg]", "gamma [deg]", "p_x [mm]", "p_y [mm]", "p_z [mm]")
    scales = (np.rad2deg(1.0),) * 3 + (1e3,) * 3
    for index, ax in enumerate(axes.flat):
        scale = scales[index]
        for number, demo in enumerate(learned.demonstrations):
            ax.plot(
                demo.t,
                demo.pose[:, index] * scale,
                color="tab:green",
                lw=0.7,
                label="demonstrations" if number == 0 else None,
            )
        mean = learned.pose[:, index] * scale
        sigma = np.sqrt(learned.covariance[:, index, index]) * scale
        ax.fill_between(learned.t, mean - 2 * sigma, mean + 2 * sigma, color="tab:red", alpha=0.15)
        ax.plot(learned.t, mean, color="tab:red", lw=1.6, label="GMR mean (2 sigma band)")
        ax.set_ylabel(names[index], fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes[1]:
        ax.set_xlabel("t [s]", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Drinking: five demonstrations (capture frame) and the GMR path", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def draw_all(
    records: Sequence[RunRecord],
    out: Path,
    rate_floor: float,
    floors: Mapping[str, tuple[float, float]],
) -> list[Path]:
    """Every figure the records allow, into ``out``; returns the paths written.

    ``floors`` maps a trajectory to its fixed-input floor (worst joint's rate, max |e| in deg).
    """
    trajectories = [t for t in ("circle", "drinking") if any(r.trajectory == t for r in records)]
    written = [
        draw_convergence(records, trajectories, rate_floor, floors, out / "fig6_max_error.png")
    ]
    titles = {
        "circle": ("fig7_circle_joints.png", "Circle: joint angles at several iterations"),
        "drinking": ("fig10_drinking_joints.png", "Drinking: joint angles at several iterations"),
    }
    for trajectory in trajectories:
        name, title = titles[trajectory]
        written.append(draw_joints(records, trajectory, out / name, title))
    if "circle" in trajectories:
        written.append(draw_input(records, "circle", 3, out / "fig8_circle_input_a4.png"))
        written.append(draw_cartesian(records, "circle", out / "fig9_circle_cartesian.png"))
    written.append(draw_gmr(out / "fig3_gmr_drinking.png"))
    return written
