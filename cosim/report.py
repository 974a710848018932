"""Reports over many runs: runs of one setting at several seeds grouped into a mean
and its 95% interval, labelled by what differs between the settings; and the
series a sweep draws (every summary metric against the varied key)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from cosim.sweep import SEED_KEYS

POLICY_KEYS = ("dispatch.policy", "dispatch.travel_times")


@dataclass(frozen=True)
class Estimate:
    mean: float
    half_width: float  # of the 95% interval (Student's t over the runs); nan for one run
    n: int

    def __str__(self) -> str:
        if math.isnan(self.mean):
            return "-"
        digits = 3 if abs(self.mean) < 10 else 1
        if self.n < 2:
            return f"{self.mean:.{digits}f}"
        return f"{self.mean:.{digits}f} ± {self.half_width:.{digits}f}"


def estimate(values: Sequence[float]) -> Estimate:
    """Mean and 95% interval half-width of the finite values."""
    x = np.asarray([v for v in values if v is not None], dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return Estimate(math.nan, math.nan, 0)
    if x.size == 1:
        return Estimate(float(x[0]), math.nan, 1)
    half = float(stats.t.ppf(0.975, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return Estimate(float(x.mean()), half, int(x.size))


def number(value: Any) -> float:
    """A summary value as a float (nan where it is not a number)."""
    if isinstance(value, bool):
        return float(value)
    if isinstance(value, (int, float)):
        return float(value)
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def flat_config(config: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """{"sim": {"seed": 0}} as {"sim.seed": 0}."""
    return {f"{s}.{k}": v for s, keys in config.items() for k, v in keys.items()}


def group_runs(configs: Sequence[Mapping[str, Any]]) -> tuple[list[list[int]], list[str]]:
    """Runs whose flat configurations differ only in their seeds form a group; each
    group is labelled by its policy and mode, then the other keys that differ between
    groups, and its size (or, alone, its seeds where those differ). Returns the groups (run
    indices, in first-seen order) and their labels."""
    keys = sorted({k for c in configs for k in c})
    differ = [k for k in keys if len({repr(c.get(k)) for c in configs}) > 1]
    setting = [k for k in differ if k not in SEED_KEYS]
    groups: dict[tuple[str, ...], list[int]] = {}
    for i, c in enumerate(configs):
        groups.setdefault(tuple(repr(c.get(k)) for k in setting), []).append(i)
    labels = []
    for members in groups.values():
        c = configs[members[0]]
        mode = _value(c, "dispatch.travel_times")
        parts = ["/".join(v for v in (str(c.get("dispatch.policy")), mode) if v)]
        parts += [_short(k, c.get(k)) for k in setting if k not in POLICY_KEYS]
        if len(members) > 1:
            parts.append(f"n={len(members)}")
        elif any(k in SEED_KEYS for k in differ):
            parts += [_short(k, c.get(k)) for k in differ if k in SEED_KEYS]
        labels.append(" ".join(parts))
    return list(groups.values()), labels


def _value(row: Mapping[str, Any], key: str) -> str:
    """A row's (or a config's) value of `key`, by its full or its last name; no travel-time
    mode for SUMO's own dispatchers, which plan on none of ours."""
    if key == "dispatch.travel_times":
        policy = str(row.get("dispatch.policy", row.get("policy", "")))
        if policy.startswith("sumo:"):
            return ""
    return str(row.get(key, row.get(key.split(".")[-1], "")))


def _short(key: str, value: Any) -> str:
    return f"{key.split('.')[-1]}={value}"


@dataclass(frozen=True)
class Series:
    """One line of a sweep figure: a metric's estimate at each x."""

    label: str
    x: list[Any]
    y: list[Estimate]


def sweep_series(
    rows: Sequence[Mapping[str, Any]], varied: Sequence[str], metric: str
) -> tuple[str | None, list[Series]]:
    """The lines of `metric` against the sweep's x key: the first varied key that is
    neither a seed nor the policy or mode, with numbers for values (else the first
    such key at all, else None: one point per line). One line per policy, mode and
    other varied key; complete runs only, seeds pooled."""
    keys = [k for k in varied if k not in SEED_KEYS]
    candidates = [k for k in keys if k not in POLICY_KEYS]
    numeric = [k for k in candidates if all(not math.isnan(number(r.get(k))) for r in rows)]
    x_key = numeric[0] if numeric else (candidates[0] if candidates else None)
    line_keys = [k for k in keys if k != x_key]
    if "dispatch.policy" not in line_keys:
        line_keys = ["dispatch.policy", *line_keys]
    lines: dict[tuple[str, ...], dict[Any, list[float]]] = {}
    for r in rows:
        if r.get("status") != "complete":
            continue
        name = tuple(_value(r, k) for k in line_keys)
        x = r.get(x_key, "") if x_key else ""
        if x_key in numeric:
            x = number(x)
        lines.setdefault(name, {}).setdefault(x, []).append(number(r.get(metric)))
    out = []
    for name, points in lines.items():
        label = " ".join(v if k in POLICY_KEYS else f"{k.split('.')[-1]}={v}"
                         for k, v in zip(line_keys, name, strict=True) if v)  # fmt: skip
        xs = sorted(points, key=lambda v: (isinstance(v, str), v))
        out.append(Series(label, xs, [estimate(points[x]) for x in xs]))
    return x_key, out


def sweep_table(
    rows: Sequence[Mapping[str, Any]], varied: Sequence[str], metric: str, *,
    percent: bool = False,
) -> str:  # fmt: skip
    """A Markdown table of `metric`: one row per line of the sweep's figure, one column
    per value of its x key; each cell the mean, the half-width of its 95% interval and
    the number of seeds (as in the figures)."""
    x_key, lines = sweep_series(rows, varied, metric)
    xs = sorted({x for line in lines for x in line.x}, key=lambda v: (isinstance(v, str), v))

    def cell(e: Estimate | None) -> str:
        if e is None or e.n == 0:
            return ""
        scale, unit = (100.0, "%") if percent else (1.0, "")
        digits = 1 if percent or abs(e.mean) >= 10 else 3
        text = f"{scale * e.mean:.{digits}f}{unit}"
        if e.n > 1:
            text += f" ± {scale * e.half_width:.{digits}f}"
        return f"{text} (n={e.n})"

    head = (x_key or "").split(".")[-1] or "run"
    out = [f"| {head} | " + " | ".join(str(x) for x in xs) + " |",
           "|---" * (len(xs) + 1) + "|"]  # fmt: skip
    for line in sorted(lines, key=lambda line: line.label):
        at = dict(zip(line.x, line.y, strict=True))
        out.append(f"| {line.label} | " + " | ".join(cell(at.get(x)) for x in xs) + " |")
    return "\n".join(out) + "\n"


# The comparisons a study asks for: (key, baseline, alternative).
CONTRASTS = [
    ("dispatch.travel_times", "static", "dynamic"),
    ("dispatch.travel_times", "dynamic", "predictive"),
    ("dispatch.policy", "reactive", "dpgmm"),
]


@dataclass(frozen=True)
class Contrast:
    key: str
    baseline: str
    alternative: str
    setting: str  # the other varied keys' values, e.g. "background_scale=0.16 reactive"
    difference: Estimate  # alternative minus baseline, paired by seeds


def paired_contrasts(
    rows: Sequence[Mapping[str, Any]], varied: Sequence[str], metric: str
) -> list[Contrast]:
    """For each of CONTRASTS the sweep varies, `metric` of the alternative minus the
    baseline at every setting of the other varied keys, paired by seeds (a seed set
    counts where both ran to completion)."""
    keys = [k for k in varied if k not in SEED_KEYS]
    seeds = [k for k in varied if k in SEED_KEYS]
    out = []
    for key, a, b in CONTRASTS:
        if key not in keys:
            continue
        others = [k for k in keys if k != key]
        cells: dict[tuple[str, ...], dict[tuple[str, ...], dict[str, float]]] = {}
        for r in rows:
            if r.get("status") != "complete" or str(r.get(key)) not in (a, b):
                continue
            setting = tuple(str(r.get(k, "")) for k in others)
            seed = tuple(str(r.get(k, "")) for k in seeds)
            cells.setdefault(setting, {}).setdefault(seed, {})[str(r.get(key))] = number(
                r.get(metric))
        for setting in sorted(cells, key=lambda t: [(_sort_number(v), v) for v in t]):
            diffs = [v[b] - v[a] for v in cells[setting].values() if a in v and b in v]
            if not diffs:
                continue
            label = " ".join(v if k in POLICY_KEYS else f"{k.split('.')[-1]}={v}"
                             for k, v in zip(others, setting, strict=True))  # fmt: skip
            out.append(Contrast(key, a, b, label, estimate(diffs)))
    return out


def _sort_number(text: str) -> float:
    value = number(text)
    return value if not math.isnan(value) else math.inf


SWEEP_PANELS = [
    ("ontime_rate", "on-time rate"),
    ("service_rate", "service rate"),
    ("wait_mean_s", "mean wait (s)"),
    ("delay_mean_s", "mean delay (s)"),
    ("customers_per_vehicle_mean", "customers per vehicle"),
    ("distance_per_served_km", "km per served customer"),
]
_NOT_METRICS = {"exit_status", "seed", *SEED_KEYS}


def write_sweep_figures(
    rows: Sequence[Mapping[str, Any]], varied: Sequence[str], out: Path
) -> tuple[str | None, list[Series]]:
    """sweep.png (the main metrics) and figures/<metric>.png for every numeric summary
    metric, against the sweep's x key; returns the x key and the on-time lines."""
    import matplotlib.pyplot as plt

    from cosim._io import atomic_path, ensure_output_dir
    from cosim.plots import plot_sweep

    complete = [r for r in rows if r.get("status") == "complete"]
    metrics = sorted({k for r in complete for k, v in r.items()
                      if k not in varied and not math.isnan(number(v))} - _NOT_METRICS)  # fmt: skip
    figures = ensure_output_dir(out / "figures")
    names = dict(SWEEP_PANELS)

    def save(fig: Any, path: Path, dpi: int) -> None:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=dpi, bbox_inches="tight")
        plt.close(fig)

    x_key, ontime = sweep_series(rows, varied, "ontime_rate")
    for metric in metrics:
        lines = sweep_series(rows, varied, metric)[1]
        title = names.get(metric, metric)
        save(plot_sweep(x_key, [(title, lines)], columns=1,
                        shares={title} if metric.endswith("_rate") else set())[0],
             figures / f"{metric}.png", 110)  # fmt: skip
    panels = [(title, sweep_series(rows, varied, key)[1]) for key, title in SWEEP_PANELS]
    rates = {title for key, title in SWEEP_PANELS if key.endswith("_rate")}
    save(plot_sweep(x_key, panels, shares=rates)[0], out / "sweep.png", 130)
    return x_key, ontime
