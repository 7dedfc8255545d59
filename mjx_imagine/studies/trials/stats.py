"""The statistics of a sweep's recorded runs: completion times, the paper's one-sided Mann-Whitney U
tests, the paired supplement, the Table I analogue's rows and stats.json.

Unfinished runs (the robot had not crossed the finish line at the time cap) are never counted as
finished: means, medians and skews are over finished runs, with the success rate beside them. The U
tests are computed twice: primary, every run with an unfinished run entered at the cap (a censored
value; as the cap is common and every finished time lies below it, the ranks are exact except for
ties among the unfinished), and finished runs only."""

from __future__ import annotations

import dataclasses
import math
import pathlib

from mjx_imagine.studies.trials.grid import ALPHA, FORMAT, PAPER_P, PAPER_SKEW, PAPER_TABLE
from mjx_imagine.studies.trials.store import check_folder, read_report_rows, read_spec


def _float(v):
    """JSON-safe float: NaN and inf become None."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def fmt(v, spec=".2f", none="-") -> str:
    """A number for a table or a label; `none` for a missing one."""
    return none if v is None else format(v, spec)


def hms(seconds: float) -> str:
    """Seconds as H:MM:SS."""
    seconds = max(0, int(round(seconds)))
    return f"{seconds // 3600:d}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def completion_times(rows, at_cap: bool) -> list[float]:
    """Real seconds to the finish; with at_cap, unfinished runs enter at their time cap."""
    return [float(r["real_seconds"]) if r["finished"] else float(r["max_seconds"])
            for r in rows if r["finished"] or at_cap]


def u_test(x, y) -> dict:
    """The paper's one-sided Mann-Whitney U: H1 is that y (a CI search) has lower times than x."""
    from scipy import stats

    out = {"n_random": len(x), "n_other": len(y), "alternative": "greater",
           "U": None, "p": None, "p_two_sided": None, "p_random_faster": None}
    if not x or not y:
        return out
    res = stats.mannwhitneyu(x, y, alternative="greater")
    out.update(U=_float(res.statistic), p=_float(res.pvalue),
               p_two_sided=_float(stats.mannwhitneyu(x, y, alternative="two-sided").pvalue),
               p_random_faster=_float(stats.mannwhitneyu(x, y, alternative="less").pvalue))
    return out


def paired_test(pairs) -> dict:
    """Supplement: Wilcoxon signed-rank on (random, other) times of the same config, terrain and
    trial (the same terrain file), unfinished at the cap; H1: the other search is faster."""
    from scipy import stats

    out = {"pairs": len(pairs), "alternative": "greater", "statistic": None, "p": None}
    diffs = [a - b for a, b in pairs]
    if len(pairs) < 2 or not any(diffs):
        return out
    res = stats.wilcoxon([a for a, _ in pairs], [b for _, b in pairs], alternative="greater")
    out.update(statistic=_float(res.statistic), p=_float(res.pvalue))
    return out


def describe_times(times) -> dict:
    import numpy as np
    from scipy import stats

    if not times:
        return {"n": 0, "mean": None, "median": None, "std": None, "skew": None}
    a = np.asarray(times, float)
    return {"n": int(a.size), "mean": _float(a.mean()), "median": _float(np.median(a)),
            "std": _float(a.std(ddof=1)) if a.size > 1 else None,
            # equal times have no skew (scipy would warn of a precision loss and return NaN)
            "skew": (_float(stats.skew(a)) if np.ptp(a) > 0 else None) if a.size > 2 else None}


@dataclasses.dataclass
class Grid:
    """The recorded runs, with the grid's configs, terrains and searches in the sweep's order."""

    rows: list[dict]
    configs: list[str]
    terrains: list[str]
    algos: list[str]
    trials: int
    cap: float | None

    def cell(self, config, terrain, algo) -> list[dict]:
        return [r for r in self.rows if r["config"] == config and r["terrain"] == terrain
                and r["algo"] == algo]


def load_grid(out: pathlib.Path) -> tuple[Grid, dict, dict]:
    """(the grid, sweep.json's usable fields ({} if unreadable), what reading trials.jsonl skipped:
    its damaged lines are left out). Raises InputError when no line holds a run to report."""
    check_folder(out)
    runs, info = read_report_rows(out / "trials.jsonl")
    spec = read_spec(out)
    rows = list(runs.values())

    def order(field, declared):
        seen = list(declared or [])
        for r in rows:
            if r[field] not in seen:
                seen.append(r[field])
        return seen

    caps = sorted({float(r["max_seconds"]) for r in rows})
    grid = Grid(rows, order("config", spec.get("configs")), order("terrain", spec.get("terrains")),
                order("algo", spec.get("algos")),
                # without sweep.json's count, the trials the runs hold
                spec.get("trials", 1 + max((r["trial"] for r in rows
                                            if isinstance(r["trial"], int)), default=-1)),
                caps[-1] if caps else spec.get("max_seconds"))
    return grid, spec, info


TABLE_FIELDS = ("config", "generations", "population", "terrain", "algo", "runs", "finished",
                "success_rate", "mean_real_seconds", "median_real_seconds", "std_real_seconds",
                "mean_real_seconds_at_cap", "mean_wall_seconds", "mean_stuck_events",
                "paper_mean_real_seconds", "p_vs_random")


def table_rows(grid: Grid) -> list[dict]:
    """One row per config x terrain x search with runs: the Table I analogue."""
    import numpy as np

    out = []
    for config in grid.configs:
        g, p = (int(v) for v in config.split("x"))
        for terrain in grid.terrains:
            reference = completion_times(grid.cell(config, terrain, "random"), at_cap=True)
            for algo in grid.algos:
                rows = grid.cell(config, terrain, algo)
                if not rows:
                    continue
                finished = completion_times(rows, at_cap=False)
                d = describe_times(finished)
                at_cap = completion_times(rows, at_cap=True)
                pv = None
                if algo != "random" and reference:
                    pv = u_test(reference, at_cap)["p"]
                out.append({
                    "config": config, "generations": g, "population": p, "terrain": terrain,
                    "algo": algo, "runs": len(rows), "finished": len(finished),
                    "success_rate": len(finished) / len(rows),
                    "mean_real_seconds": d["mean"], "median_real_seconds": d["median"],
                    "std_real_seconds": d["std"],
                    "mean_real_seconds_at_cap": _float(np.mean(at_cap)),
                    "mean_wall_seconds": _float(np.mean([r["wall_seconds"] for r in rows])),
                    "mean_stuck_events": _float(np.mean([r["stuck_events"] for r in rows])),
                    "paper_mean_real_seconds": PAPER_TABLE.get((config, terrain, algo)),
                    "p_vs_random": pv,
                })
    return out


def statistics(grid: Grid) -> dict:
    """stats.json: the paper's pooled U tests and skews, plus supplements."""
    by_algo = {a: [r for r in grid.rows if r["algo"] == a] for a in grid.algos}
    paper_cells = [r for r in grid.rows if (r["config"], r["terrain"], r["algo"]) in PAPER_TABLE]
    others = [a for a in grid.algos if a != "random"]

    def tests(rows, at_cap):
        x = completion_times([r for r in rows if r["algo"] == "random"], at_cap)
        return {a: u_test(x, completion_times([r for r in rows if r["algo"] == a], at_cap))
                for a in others} if "random" in grid.algos else {}

    index = {(r["config"], r["terrain"], r["trial"], r["algo"]): r for r in grid.rows}

    def time_at_cap(r):
        return completion_times([r], at_cap=True)[0]

    paired = {}
    if "random" in grid.algos:
        for a in others:
            pairs = [(time_at_cap(r), time_at_cap(index[k[:3] + (a,)]))
                     for k, r in index.items() if k[3] == "random" and k[:3] + (a,) in index]
            paired[a] = paired_test(pairs)
    by_terrain = {t: tests([r for r in grid.rows if r["terrain"] == t], True) for t in grid.terrains}
    by_config = {c: tests([r for r in grid.rows if r["config"] == c], True) for c in grid.configs}
    return {
        "format": FORMAT,
        "runs": len(grid.rows),
        "finished": sum(r["finished"] for r in grid.rows),
        "unfinished": sum(not r["finished"] for r in grid.rows),
        "cap_seconds": grid.cap,
        "unfinished_treatment": (
            "skew, density and the table's mean/median: finished runs only (unfinished counted in "
            "the success rate). U tests, primary ('unfinished_at_cap'): every run, an unfinished run "
            "entered at the time cap as a censored value, whose rank is exact because the cap is "
            "common and every finished time lies below it. 'finished_only': unfinished runs "
            "excluded (their number is n_random/n_other's shortfall against 'unfinished_at_cap')."),
        "completion_times": {
            a: describe_times(completion_times(rows, False)) | {
                "runs": len(rows), "unfinished": sum(not r["finished"] for r in rows),
                "success_rate": _float(sum(r["finished"] for r in rows) / len(rows)) if rows else None}
            for a, rows in by_algo.items()},
        "u_tests": {
            "test": "scipy.stats.mannwhitneyu(random, other, alternative='greater') over completion "
                    "times pooled across the grid, as the paper did; H1: the other search's times "
                    "are lower. p_two_sided and p_random_faster (alternative='less') are beside it.",
            "primary": "unfinished_at_cap",
            "unfinished_at_cap": tests(grid.rows, True),
            "finished_only": tests(grid.rows, False),
            "paper_cells_finished_only": tests(paper_cells, False),
            "paper_cells_unfinished_at_cap": tests(paper_cells, True),
        },
        "supplements": {
            "paired_wilcoxon_same_terrain_file": paired,
            "u_tests_by_terrain_at_cap": by_terrain,
            "u_tests_by_config_at_cap": by_config,
        },
        "paper": {"p": PAPER_P, "skew": PAPER_SKEW, "alpha": ALPHA},
    }
