"""The paper's simulation (Section IV-A): plant (44), reference (45), MFAILC against UCHAILC.

Usage::

    kst-experiments paper-sim [--seeds N] [--iterations K] [--json FILE] [--plot FILE]
        [--readings]

(``python -m controller.experiments.paper_sim`` is the same, kept as an alias for one release.)

Readings (R11 and R13-R16 of ``docs/laws.md``): the time grid is t = 0..300; the input u(t)
produces the output y(t+1), so the law works on signals of T = 302 samples with ``y[0]`` = y(0) =
0.5 (the paper's MATLAB y(1)) and ``y_d[t+1]`` the reference (45) at t; the input at sample 301 is
never applied. Every iteration starts from y(0) = 0.5 with u_1 = 0; the earlier outputs that the
second branch of (44) reads at t = 150 (y(149), y(148)) are in range. a(t) = 1 + round(t/50)/10
with MATLAB rounding (half away from zero). d_k(t) = 0.1 rand, uniform on [0, 0.1), fresh at every
t and k, drawn once per seed with ``numpy.random.default_rng(seed)`` and shared by every law. The
metric is max over t = 0..300 of |e_k(t+1)|, its median over seeds. An output that leaves [-1000,
1000] is clamped there and its seed is counted as blown up.

Seeds are run side by side as the columns of the law's (T, n) signals: the laws act sample by
sample, so column j is exactly the run of seed j.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from controller import atomic
from controller.laws import Mfailc, MfailcParams, Uchailc, UchailcParams
from controller.laws.state import LearningLaw

FloatArray = NDArray[np.float64]

HORIZON = 300
"""Last time index t of (44) and (45)."""
N_SAMPLES = HORIZON + 2
"""Signal length: y(0)..y(301) and u(0)..u(301), the last input unused."""
Y0 = 0.5
DISTURBANCE_AMPLITUDE = 0.1
OUTPUT_LIMIT = 1000.0
TABLE_ITERATIONS = (1, 2, 5, 10, 20, 30, 40, 50, 100)
THRESHOLDS = (0.2, 0.1)

UCHAILC_PAPER = replace(UchailcParams(), phi1=10.0, d_bar=DISTURBANCE_AMPLITUDE)
"""UCHAILC with the paper's parameters (Section IV-B, the defaults of :class:`UchailcParams`) and
its simulation's φ̂1 = 10, with d̄ the disturbance's bound."""
MFAILC_HOU = replace(MfailcParams(), phi1=10.0)
"""MFAILC with Hou-style gains (the defaults of :class:`MfailcParams`; the paper gives no MFAILC
parameters) and the paper's simulation's φ̂1 = 10."""
MFAILC_MATCHED = MfailcParams(
    eta=UCHAILC_PAPER.beta2,
    mu=UCHAILC_PAPER.delta2,
    rho=UCHAILC_PAPER.beta4,
    lam=UCHAILC_PAPER.delta4,
    phi1=10.0,
)
"""MFAILC at UCHAILC's step sizes: η = β2, μ = δ2, ρ = β4, λ = δ4."""

LAWS: dict[str, Callable[[int], LearningLaw]] = {
    "uchailc": lambda n: Uchailc(UCHAILC_PAPER, n),
    "mfailc_hou": lambda n: Mfailc(MFAILC_HOU, n),
    "mfailc_matched": lambda n: Mfailc(MFAILC_MATCHED, n),
}
READINGS: dict[str, UchailcParams] = {
    "uchailc_printed_25": replace(UCHAILC_PAPER, phi_high_order_form="printed"),
    "uchailc_printed_omega": replace(UCHAILC_PAPER, omega_sign="minus"),
    "uchailc_printed_both": replace(
        UCHAILC_PAPER, phi_high_order_form="printed", omega_sign="minus"
    ),
    "uchailc_no_compensation": replace(UCHAILC_PAPER, compensation=False),
    "uchailc_first_order": replace(UCHAILC_PAPER, alpha=(1.0,), mu=(1.0,)),
}
"""UCHAILC with the printed readings R3/R4 of ``docs/laws.md``, and with parts switched off."""


def matlab_round(x: FloatArray) -> FloatArray:
    """Round half away from zero, as MATLAB's ``round`` does (``numpy.round`` rounds to even)."""
    rounded: FloatArray = np.sign(x) * np.floor(np.abs(x) + 0.5)
    return rounded


def reference() -> FloatArray:
    """Desired outputs (45), shape (N_SAMPLES,): entry t+1 is y_d(t+1); entry 0 is y(0)."""
    t = np.arange(HORIZON + 1, dtype=np.float64)
    square = 0.5 * (-1.0) ** matlab_round(t / 100.0)
    wave = 0.5 * np.sin(np.pi * t / 100.0) + 0.3 * np.cos(np.pi * t / 50.0)
    y_d = np.where((t > 150) & (t <= 200), wave, square)
    return np.concatenate(([Y0], y_d))


def gain_a(t: int) -> float:
    """Time-varying input gain a(t) = 1 + round(t/50)/10 of the second branch of (44)."""
    return 1.0 + float(matlab_round(np.array(t / 50.0))) / 10.0


def simulate(u: FloatArray, d: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
    """One iteration of plant (44) for several runs side by side.

    Parameters
    ----------
    u : ndarray, shape (N_SAMPLES, n), inputs u(t) (entry 301 unused).
    d : ndarray, shape (HORIZON + 1, n), disturbances d(t) for t = 0..300.

    Returns
    -------
    y : ndarray, shape (N_SAMPLES, n), outputs y(0)..y(301), clamped to +-OUTPUT_LIMIT.
    clamped : ndarray, shape (n,), whether a run's output reached the clamp.
    """
    y = np.empty_like(u)
    y[0] = Y0
    clamped = np.zeros(u.shape[1], dtype=bool)
    for t in range(HORIZON + 1):
        v = u[t] + d[t]
        if t < 150:
            nxt = y[t] / (1.0 + y[t] ** 2) + v**3
        else:
            y1, y2 = y[t - 1], y[t - 2]
            nxt = (y[t] * y1 * y2 * u[t - 1] * (y2 - 1.0) + gain_a(t) * v) / (1.0 + y1**2 + y2**2)
        clamped |= np.abs(nxt) > OUTPUT_LIMIT
        y[t + 1] = np.clip(nxt, -OUTPUT_LIMIT, OUTPUT_LIMIT)
    return y, clamped


def disturbances(seed: int, iterations: int) -> FloatArray:
    """d_k(t) = 0.1 rand for k = 1..iterations, t = 0..300, shape (iterations, HORIZON + 1)."""
    rng = np.random.default_rng(seed)
    return DISTURBANCE_AMPLITUDE * rng.random((iterations, HORIZON + 1))


@dataclass(frozen=True)
class LawRun:
    """Result of one law over all seeds.

    Attributes
    ----------
    max_abs_error : ndarray, shape (K, N), max over t of |e_k(t+1)| per iteration and seed.
    blown_up : ndarray, shape (N,), whether the seed's output reached the clamp.
    """

    max_abs_error: FloatArray
    blown_up: NDArray[np.bool_]

    @property
    def median(self) -> FloatArray:
        """Median over seeds of max |e_k(t+1)|, shape (K,)."""
        median: FloatArray = np.median(self.max_abs_error, axis=1)
        return median


def run_law(law: LearningLaw, draws: FloatArray) -> LawRun:
    """Run one law on plant (44) for every seed.

    Parameters
    ----------
    law : a law made for n = N columns.
    draws : ndarray, shape (N, K, HORIZON + 1), the disturbances of every seed and iteration.
    """
    n_seeds, iterations, _ = draws.shape
    y_d = np.repeat(reference()[:, None], n_seeds, axis=1)
    state = law.initial_state(np.zeros((N_SAMPLES, n_seeds)), y_d)
    errors = np.empty((iterations, n_seeds))
    blown_up = np.zeros(n_seeds, dtype=bool)
    for k in range(iterations):
        y, clamped = simulate(state.u, draws[:, k, :].T)
        blown_up |= clamped
        errors[k] = np.abs(y_d[1:] - y[1:]).max(axis=0)
        state = law.update(state, y)
    return LawRun(max_abs_error=errors, blown_up=blown_up)


def inverse_input() -> FloatArray:
    """The fixed input that makes (44) follow (45) exactly when d(t) sits at its mean 0.05.

    Found by inverting (44) along y_d; shape (N_SAMPLES,). It gives the noise floor of a fixed
    feed-forward input, which no learning law can beat on average when d is fresh every iteration.
    """
    y_d = reference()
    u = np.zeros(N_SAMPLES)
    mean_d = DISTURBANCE_AMPLITUDE / 2.0
    for t in range(HORIZON + 1):
        if t < 150:
            u[t] = np.cbrt(y_d[t + 1] - y_d[t] / (1.0 + y_d[t] ** 2)) - mean_d
        else:
            y1, y2 = y_d[t - 1], y_d[t - 2]
            coupling = y_d[t] * y1 * y2 * u[t - 1] * (y2 - 1.0)
            u[t] = (y_d[t + 1] * (1.0 + y1**2 + y2**2) - coupling) / gain_a(t) - mean_d
    return u


def noise_floor(draws: FloatArray) -> FloatArray:
    """Max |e(t+1)| of the fixed :func:`inverse_input` for every seed and iteration, (K, N)."""
    n_seeds, iterations, _ = draws.shape
    u = np.repeat(inverse_input()[:, None], n_seeds, axis=1)
    y_d = reference()[:, None]
    errors = np.empty((iterations, n_seeds))
    for k in range(iterations):
        y, _ = simulate(u, draws[:, k, :].T)
        errors[k] = np.abs(y_d[1:] - y[1:]).max(axis=0)
    return errors


def iterations_to_reach(median: FloatArray, threshold: float) -> int | None:
    """First iteration (1-based) whose median max |e| is at most ``threshold``, or None."""
    reached = np.flatnonzero(median <= threshold)
    return int(reached[0]) + 1 if reached.size else None


def format_table(medians: dict[str, FloatArray], floor: float) -> str:
    """Markdown table: median max |e| at chosen iterations and the last; iterations to reach."""
    iterations = len(next(iter(medians.values())))
    shown = [k for k in TABLE_ITERATIONS if k < iterations] + [iterations]
    header = ["law", *[f"k={k}" for k in shown], *[f"to {t:g}" for t in THRESHOLDS]]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name, median in medians.items():
        reach = [iterations_to_reach(median, t) for t in THRESHOLDS]
        cells = [f"{median[k - 1]:.3f}" for k in shown]
        cells += ["never" if r is None else str(r) for r in reach]
        lines.append("| " + " | ".join([name, *cells]) + " |")
    floor_cells = [f"{floor:.3f}"] * len(shown) + ["", ""]
    lines.append("| " + " | ".join(["fixed inverse input (floor)", *floor_cells]) + " |")
    return "\n".join(lines)


def plot_figure(runs: dict[str, LawRun], floor: float, path: Path) -> None:
    """Draw the paper's Fig. 6: maximum tracking error per iteration, median and quartiles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    for name, result in runs.items():
        iterations = np.arange(1, result.max_abs_error.shape[0] + 1)
        low, high = np.percentile(result.max_abs_error, [25, 75], axis=1)
        (line,) = ax.plot(iterations, result.median, label=name)
        ax.fill_between(iterations, low, high, color=line.get_color(), alpha=0.2)
    ax.axhline(floor, color="black", linestyle=":", label="fixed inverse input (floor)")
    ax.set_xlabel("iteration k")
    ax.set_ylabel("max_t |e_k(t+1)| (median, quartiles)")
    ax.set_ylim(0.0, 1.2)
    ax.set_title("Plant (44), reference (45): maximum tracking error")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _uchailc_with(params: UchailcParams) -> Callable[[int], LearningLaw]:
    return lambda n: Uchailc(params, n)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the simulation, print the table, and write the JSON and the figure if asked."""
    parser = argparse.ArgumentParser(prog="kst-experiments paper-sim")
    parser.add_argument("--seeds", type=int, default=20, help="seeds 0..N-1 (default 20)")
    parser.add_argument("--iterations", type=int, default=100, help="iterations (default 100)")
    parser.add_argument("--json", type=Path, help="write median max |e| per iteration here")
    parser.add_argument("--plot", type=Path, help="draw the paper's Fig. 6 here")
    parser.add_argument(
        "--readings",
        action="store_true",
        help="also run UCHAILC with the printed (25) and (10) and with parts switched off",
    )
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.iterations < 1:
        parser.error("--seeds and --iterations must be positive")

    draws = np.stack([disturbances(seed, args.iterations) for seed in range(args.seeds)])
    laws = dict(LAWS)
    if args.readings:
        laws.update({name: _uchailc_with(params) for name, params in READINGS.items()})
    runs = {name: run_law(make(args.seeds), draws) for name, make in laws.items()}
    floor = float(np.median(noise_floor(draws)))
    medians = {name: result.median for name, result in runs.items()}
    print(f"plant (44), reference (45): {args.seeds} seeds, {args.iterations} iterations")
    print(format_table(medians, floor))
    for name, result in runs.items():
        print(f"{name}: {int(result.blown_up.sum())} of {args.seeds} seeds blew up")
    if args.json is not None:
        document = {
            "iterations": list(range(1, args.iterations + 1)),
            "laws": {name: {"median_max_abs_error": m.tolist()} for name, m in medians.items()},
        }
        atomic.write_bytes(args.json, (json.dumps(document, indent=1) + "\n").encode())
    if args.plot is not None:
        plot_figure(runs, floor, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
