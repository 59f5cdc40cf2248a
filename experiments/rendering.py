"""The robot tables as Markdown and as a JSON document, from run records and their summaries.

The law parameters shown are the records' own (:attr:`RunRecord.params`), never the current
configuration's: records made earlier with other parameters render with the parameters they ran
with. Records older than ``robot-run/3`` carry none, and render as "parameters not recorded". A
variant whose records ran with different parameters is refused (:class:`MixedParametersError`):
its medians over seeds would mix two laws.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from experiments.robot_runs import RunRecord
from experiments.statistics import (
    ABS_BOUND_DEG,
    COMPARISON_ITERATIONS,
    GROWTH_WINDOWS,
    RATE_BOUND,
    LawSummary,
    SeedResult,
    Summaries,
    comparison_first_sample,
    median_iteration,
    run_metrics,
)
from experiments.variants import Variant

__all__ = [
    "DOCUMENT_FORMAT",
    "JSON_DIGITS",
    "NOT_RECORDED",
    "TABLE_ITERATIONS",
    "MixedParametersError",
    "RecordedParameters",
    "comparison_markdown",
    "document",
    "markdown",
    "parameters_markdown",
    "recorded_parameters",
    "to_json",
]

FloatArray = NDArray[np.float64]

DOCUMENT_FORMAT = "robot-tables/3"
JSON_DIGITS = 6
"""Significant digits of the floats in the JSON document."""
TABLE_ITERATIONS = (5, 10, 20, 30, 40)
"""Iterations shown in the paper's Tables I and II."""
NOT_RECORDED = "parameters not recorded"
"""What the tables say for a variant whose records do not carry their law parameters."""


class MixedParametersError(ValueError):
    """The records of one variant ran with different law parameters."""


@dataclass(frozen=True)
class RecordedParameters:
    """The law and parameters a variant's records ran with.

    Attributes
    ----------
    law : str or None
        The law of the registry; None when no record carries it.
    params : dict or None
        Parameters by configuration key (:attr:`RunRecord.params`); None when no record
        carries them.
    runs : int
        Records of the variant.
    unrecorded : int
        Of those, the records without parameters (older than ``robot-run/3``).
    """

    law: str | None
    params: dict[str, Any] | None
    runs: int
    unrecorded: int

    def describe(self) -> str:
        """One line for the tables: ``law: key value, ...`` or :data:`NOT_RECORDED`."""
        if self.params is None:
            return NOT_RECORDED
        values = ", ".join(f"{key} {_parameter_text(v)}" for key, v in self.params.items())
        missing = (
            f" ({NOT_RECORDED} in {self.unrecorded} of {self.runs} runs)" if self.unrecorded else ""
        )
        return f"`{self.law}`: {values}{missing}"


def _parameter_text(value: Any) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(_parameter_text(item) for item in value) + "]"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def recorded_parameters(records: Sequence[RunRecord]) -> dict[str, RecordedParameters]:
    """Per variant, the law parameters its records ran with.

    Parameters
    ----------
    records : the run records of the tables.

    Returns
    -------
    variant name -> :class:`RecordedParameters`, in the order the variants first occur.

    Raises
    ------
    MixedParametersError
        If two records of one variant carry different laws or parameters; the message names the
        variant, both runs and the keys that differ.
    """
    first: dict[str, RunRecord] = {}
    runs: dict[str, int] = {}
    unrecorded: dict[str, int] = {}
    for record in records:
        name = record.variant
        runs[name] = runs.get(name, 0) + 1
        unrecorded.setdefault(name, 0)
        if record.params is None:
            unrecorded[name] += 1
            continue
        seen = first.setdefault(name, record)
        if (seen.law, seen.params) != (record.law, record.params):
            raise MixedParametersError(_disagreement(seen, record))
    return {
        name: RecordedParameters(
            law=first[name].law if name in first else None,
            params=first[name].params if name in first else None,
            runs=runs[name],
            unrecorded=unrecorded[name],
        )
        for name in runs
    }


def _disagreement(a: RunRecord, b: RunRecord) -> str:
    pa, pb = a.params or {}, b.params or {}
    keys = [key for key in {**pa, **pb} if pa.get(key) != pb.get(key)]
    differs = "; ".join(f"{key} {pa.get(key)!r} vs {pb.get(key)!r}" for key in keys)
    if a.law != b.law:
        differs = f"law {a.law!r} vs {b.law!r}" + (f"; {differs}" if differs else "")
    return (
        f"variant {a.variant}: the runs {a.trajectory} seed {a.seed} and {b.trajectory} seed "
        f"{b.seed} ran with different law parameters ({differs}); render them apart "
        "(--work-dir, --variants)"
    )


def parameters_markdown(parameters: Mapping[str, RecordedParameters]) -> str:
    """The law parameters each variant ran with, as its records say, as a Markdown table."""
    lines = [
        "#### Law parameters as run (from the records)",
        "",
        "| variant | law and parameters |",
        "|---|---|",
        *(f"| `{name}` | {p.describe()} |" for name, p in parameters.items()),
        "",
    ]
    return "\n".join(lines) + "\n"


def _table_iterations(summaries: Summaries) -> list[int]:
    """The paper's iterations that the longest variant reached (a shorter one shows '-')."""
    completed = max(s.completed for by_variant in summaries.values() for s in by_variant.values())
    shown = [k for k in TABLE_ITERATIONS if k <= completed]
    return shown if shown else [completed]


def _rate_cell(rates: FloatArray, k: int) -> str:
    """``rates[k - 1]`` to 4 decimals, '-' past the iterations completed."""
    return f"{rates[k - 1]:.4f}" if k <= rates.shape[0] else "-"


def _reach(values: Sequence[int | None], median: float | None) -> str:
    def cell(v: float | None) -> str:
        return "-" if v is None else f"{v:g}"

    return f"{cell(median)} ({', '.join(cell(v) for v in values)})"


def _growth_cell(growth: FloatArray | None) -> str:
    """The worst joint's measured growth and the joint, or '-' when not measured."""
    if growth is None:
        return "-"
    worst = int(np.argmax(growth))
    return f"{growth[worst]:.3f} (A{worst + 1})"


def _pair(value: tuple[float, int] | None) -> str:
    return "-" if value is None else f"{value[0]:.3f} (A{value[1]})"


def _median_pair(values: Sequence[tuple[float, int] | None]) -> str:
    """Median over seeds of a worst-joint growth, its range and the joints, or '-'."""
    known = [v for v in values if v is not None]
    if not known:
        return "-"
    growths = [v[0] for v in known]
    joints = ", ".join(f"A{j}" for j in sorted({v[1] for v in known}))
    spread = f"{min(growths):.3f}-{max(growths):.3f}, " if len(known) > 1 else ""
    missing = f", {len(values) - len(known)} seed(s) -" if len(known) < len(values) else ""
    return f"{float(np.median(growths)):.3f} ({spread}{joints}{missing})"


def _per_seed_k(values: Sequence[int | None]) -> str:
    return ", ".join("-" if v is None else str(v) for v in values)


def _stopped(results: Sequence[SeedResult]) -> str:
    """When the daemon's predictor would have stopped the seeds' runs, and when r doubled."""
    stops = [r.stopped_at for r in results]
    if all(v is None for v in stops):
        return "never"
    doubled = [r.doubled_at for r in results]
    return f"after k = {_per_seed_k(stops)}; r > 2x best at k = {_per_seed_k(doubled)}"


def comparison_markdown(summaries: Summaries, variants: Mapping[str, Variant]) -> str:
    """The comparison: per task, one row per variant with the worst joint's median r at
    :data:`COMPARISON_ITERATIONS`, the first k with r <= 0.01 per seed, the daemon's predicted
    growth and the measured growth; then the same per seed."""
    windows = [f"{first}-{last}" for first, last in GROWTH_WINDOWS]
    lines: list[str] = []
    for trajectory, by_variant in summaries.items():
        completed = max(s.completed for s in by_variant.values())
        shown = [k for k in COMPARISON_ITERATIONS if k <= completed]
        samples = "t >= 1" if comparison_first_sample(trajectory) else "all samples"
        lines += [
            f"#### {trajectory}: worst joint's r (eq. (46), {samples}), median over seeds",
            "",
            "| law | "
            + " | ".join(f"k = {k}" for k in shown)
            + f" | first k with r <= {RATE_BOUND:g}: median (per seed) | predicted growth after "
            "identification | predicted at the end | "
            + " | ".join(f"measured k = {w}" for w in windows)
            + " | the daemon would stop it |",
            "|---|" + "---|" * (len(shown) + 4 + len(windows)),
        ]
        for name, s in by_variant.items():
            rates = [_rate_cell(s.median_worst_rate, k) for k in shown]
            firsts = [r.first_to_rate for r in s.per_seed]
            median_first = median_iteration(firsts)
            lines.append(
                f"| `{name}` | "
                + " | ".join(rates)
                + f" | {_reach(firsts, median_first)} | "
                + _median_pair([r.predicted_first for r in s.per_seed])
                + " | "
                + _median_pair([r.predicted_last for r in s.per_seed])
                + " | "
                + " | ".join(_median_pair([r.measured[w] for r in s.per_seed]) for w in windows)
                + f" | {_stopped(s.per_seed)} |"
            )
        lines.append("")
    lines += _per_seed_markdown(summaries, variants, windows)
    return "\n".join(lines) + "\n"


def _per_seed_markdown(
    summaries: Summaries, variants: Mapping[str, Variant], windows: Sequence[str]
) -> list[str]:
    lines = [
        "#### Per seed",
        "",
        "| task | law | seed | first k with r <= 0.01 | best r (k) | max after best / best "
        "| r > 2x best at k "
        "| identified at | predicted after identification | predicted at the end | "
        + " | ".join(f"measured k = {w}" for w in windows)
        + " | stop after k |",
        "|---|---|---|---|---|---|---|---|---|---|" + "---|" * len(windows) + "---|",
    ]
    for trajectory, by_variant in summaries.items():
        for name in variants:
            s: LawSummary | None = by_variant.get(name)
            if s is None:
                continue
            for r in s.per_seed:
                lines.append(
                    f"| {trajectory} | `{name}` | {r.seed} | "
                    f"{'-' if r.first_to_rate is None else r.first_to_rate} | "
                    f"{r.best_rate:.4f} ({r.best_at}) | "
                    f"{'-' if r.after_best is None else f'{r.after_best:.2f}'} | "
                    f"{'-' if r.doubled_at is None else r.doubled_at} | "
                    f"{'-' if r.identified_at is None else r.identified_at} | "
                    f"{_pair(r.predicted_first)} | {_pair(r.predicted_last)} | "
                    + " | ".join(_pair(r.measured[w]) for w in windows)
                    + f" | {'-' if r.stopped_at is None else r.stopped_at} |"
                )
    lines.append("")
    return lines


def markdown(
    summaries: Summaries,
    variants: Mapping[str, Variant],
    parameters: Mapping[str, RecordedParameters],
    seeds: Sequence[int],
    rate_floor: float,
    patient: str,
) -> str:
    """The tables as Markdown: one paper-style rate table per variant (with the law parameters
    its records ran with, :func:`recorded_parameters`), then the summary."""
    shown = _table_iterations(summaries)
    names = [v for v in variants if any(v in by_variant for by_variant in summaries.values())]
    lines = [
        f"Median over seeds {', '.join(map(str, seeds))} (patient {patient}); rate = eq. (46) "
        f"with |y_d| floored at {rate_floor:g} rad.",
        "",
    ]
    for name in names:
        lines += [
            f"#### {name}: max tracking error rate ({variants[name].label})",
            "",
            f"Parameters as run: {parameters[name].describe()}.",
            "",
        ]
        header = ["trajectory", "joint", *[f"k = {k}" for k in shown]]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for trajectory, by_variant in summaries.items():
            if name not in by_variant:
                continue
            rate = by_variant[name].median_rate
            for joint in range(rate.shape[1]):
                cells = [_rate_cell(rate[:, joint], k) for k in shown]
                lines.append(f"| {trajectory} | j{joint + 1} | " + " | ".join(cells) + " |")
        lines.append("")
    windows = [f"{first}-{end}" for first, end in GROWTH_WINDOWS]
    lines += [
        "#### Iterations to reach, and the last iteration",
        "",
        f"Per seed, the first iteration at which every joint has r <= {RATE_BOUND:g}, and "
        f"every joint max |e| < {ABS_BOUND_DEG:g} deg: median (per seed), '-' = not reached. "
        "Worst joint at the last iteration k, median over seeds. 't >= 1': without y(0), the start "
        "posture, which no input can change. Growth: the measured factor per iteration of the "
        "RMS error over those iterations (the worst joint of the seeds' median), '-' if a seed "
        "did not get that far.",
        "",
        f"| trajectory | variant | to r <= {RATE_BOUND:g} | to max abs e < {ABS_BOUND_DEG:g} deg "
        f"| to r <= {RATE_BOUND:g}, t >= 1 | k | worst r | worst r, t >= 1 "
        "| worst max abs e [deg] | shift | "
        + " | ".join(f"growth k = {w}" for w in windows)
        + " |",
        "|---|---|---|---|---|---|---|---|---|---|" + "---|" * len(windows),
    ]
    for trajectory, by_variant in summaries.items():
        for name in names:
            if name not in by_variant:
                continue
            s = by_variant[name]
            last = s.completed
            worst_rate = float(s.median_rate[last - 1].max())
            worst_rate_from_1 = float(s.median_rate_from_1[last - 1].max())
            worst_abs = float(np.rad2deg(s.median_abs_rad[last - 1].max()))
            shifts = ", ".join(sorted({str(v) for v in s.shifts}))
            lines.append(
                f"| {trajectory} | {name} | {_reach(s.to_rate, s.median_to_rate)} | "
                f"{_reach(s.to_abs, s.median_to_abs)} | "
                f"{_reach(s.to_rate_from_1, s.median_to_rate_from_1)} | {last} | "
                f"{worst_rate:.4f} | "
                f"{worst_rate_from_1:.4f} | {worst_abs:.3f} | {shifts} | "
                + " | ".join(_growth_cell(s.growth[w]) for w in windows)
                + " |"
            )
    floors = [
        (trajectory, name, s.floor_rate, s.floor_abs_rad)
        for trajectory, by_variant in summaries.items()
        for name, s in by_variant.items()
        if s.floor_rate is not None and s.floor_abs_rad is not None
    ]
    if floors:
        lines += [
            "",
            "#### The fixed-input floor (replays without learning)",
            "",
            "Per joint, median over seeds and replays: what an input whose mean response is "
            "exactly y_d would leave, given the patient's fresh session in every iteration.",
            "",
            "| trajectory | replayed | metric | "
            + " | ".join(f"j{j + 1}" for j in range(7))
            + " |",
            "|---|---|---|" + "---|" * 7,
        ]
        for trajectory, name, floor_rate, floor_abs in floors:
            rates = " | ".join(f"{v:.4f}" for v in floor_rate)
            degs = " | ".join(f"{v:.4f}" for v in np.rad2deg(floor_abs))
            lines.append(f"| {trajectory} | {name} | r | {rates} |")
            lines.append(f"| {trajectory} | {name} | max abs e [deg] | {degs} |")
    return "\n".join(lines) + "\n"


def document(
    records: Sequence[RunRecord],
    summaries: Summaries,
    variants: Mapping[str, Variant],
    settings: Mapping[str, Any],
    rate_floor: float,
) -> dict[str, Any]:
    """The JSON document: settings, variants, every run's per-iteration metrics, the tables.

    A variant's ``law`` and ``params`` are its records' (:func:`recorded_parameters`; ``params``
    null and ``params_unrecorded`` = runs when they carry none), not the configuration's.

    Raises
    ------
    MixedParametersError
        If the records of one variant ran with different parameters.
    """
    parameters = recorded_parameters(records)

    def floats(array: FloatArray | None) -> Any:
        return None if array is None else np.asarray(array).tolist()

    runs = []
    for record in sorted(records, key=lambda r: (r.trajectory, r.variant, r.seed)):
        metrics = run_metrics(record, rate_floor)
        runs.append(
            {
                "trajectory": record.trajectory,
                "variant": record.variant,
                "seed": record.seed,
                "completed": record.completed,
                "aborted": record.aborted,
                "shift": record.shift,
                "saturated_samples": record.saturated.tolist(),
                "wall_time_s": record.wall_time_s,
                "max_error_rate": metrics.max_error_rate.tolist(),
                "max_abs_error_rad": metrics.max_abs_error_rad.tolist(),
                "identified_at": record.identified_at,
                "predicted_growth": [
                    None if not np.isfinite(row).any() else row.tolist()
                    for row in record.predicted_growth
                ],
            }
        )
    shown = _table_iterations(summaries)
    tables: dict[str, Any] = {}
    for trajectory, by_variant in summaries.items():
        tables[trajectory] = {}
        for name, s in by_variant.items():
            tables[trajectory][name] = {
                "seeds": s.seeds,
                "completed": s.completed,
                "max_error_rate_median": {
                    str(k): floats(s.median_rate[k - 1]) for k in shown if k <= s.completed
                },
                "max_abs_error_rad_median": {
                    str(k): floats(s.median_abs_rad[k - 1]) for k in shown if k <= s.completed
                },
                "median_rate_per_iteration": floats(s.median_rate),
                "median_abs_error_rad_per_iteration": floats(s.median_abs_rad),
                "iterations_to_rate": {"per_seed": s.to_rate, "median": s.median_to_rate},
                "iterations_to_abs": {"per_seed": s.to_abs, "median": s.median_to_abs},
                "median_rate_from_t1_per_iteration": floats(s.median_rate_from_1),
                "iterations_to_rate_from_t1": {
                    "per_seed": s.to_rate_from_1,
                    "median": s.median_to_rate_from_1,
                },
                "shifts": s.shifts,
                "saturated_samples": s.saturated,
                "aborted": s.aborted,
                "floor_rate": floats(s.floor_rate),
                "floor_abs_rad": floats(s.floor_abs_rad),
                "measured_growth": {w: floats(g) for w, g in s.growth.items()},
                "comparison": {
                    "first_sample": comparison_first_sample(trajectory),
                    "median_worst_rate_per_iteration": floats(s.median_worst_rate),
                    "per_seed": [r.to_dict() for r in s.per_seed],
                },
            }
    return {
        "format": DOCUMENT_FORMAT,
        "settings": dict(settings),
        "thresholds": {"max_error_rate": RATE_BOUND, "max_abs_error_deg": ABS_BOUND_DEG},
        "table_iterations": shown,
        "variants": {
            name: _variant_entry(
                variant, parameters.get(name, RecordedParameters(None, None, 0, 0))
            )
            for name, variant in variants.items()
        },
        "runs": runs,
        "tables": tables,
    }


def _variant_entry(variant: Variant, parameters: RecordedParameters) -> dict[str, Any]:
    return {
        "law": variant.law if parameters.law is None else parameters.law,
        "params": parameters.params,
        "params_unrecorded": parameters.unrecorded,
        "initial_input": variant.initial_input,
        "label": variant.label,
    }


def _significant(value: Any) -> Any:
    if isinstance(value, float):
        return float(f"{value:.{JSON_DIGITS}g}")
    if isinstance(value, list):
        return [_significant(item) for item in value]
    if isinstance(value, dict):
        return {key: _significant(item) for key, item in value.items()}
    return value


_ATOM = r"(?:-?[0-9][-0-9.e+]*|null|true|false)"
_FLAT_LIST = re.compile(rf"\[\s*({_ATOM}(?:,\s*{_ATOM})*)\s*\]")


def to_json(doc: Mapping[str, Any]) -> str:
    """The document as JSON text, floats to :data:`JSON_DIGITS` significant digits.

    Lists of plain values are written on one line each, so that the file stays small and
    readable (a (K, 7) array becomes K lines).
    """
    text = json.dumps(_significant(dict(doc)), indent=1)

    def one_line(match: re.Match[str]) -> str:
        return "[" + ", ".join(part.strip() for part in match.group(1).split(",")) + "]"

    return _FLAT_LIST.sub(one_line, text) + "\n"
