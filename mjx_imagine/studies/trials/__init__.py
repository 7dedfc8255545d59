"""The paper's grid of trials (Table I, its U tests and Fig. 5), run by `python -m mjx_imagine.trials`
(mjx_imagine/cli/trials.py, which documents the flags and the output folder).

    grid.py      the paper's constants, one run (Run), the sweep's definition (Sweep), terrain files
    store.py     the sweep folder: sweep.json, trials.jsonl's rows, the lock, sessions.jsonl
    execute.py   running the runs: one run, its row, the process pool, the mjx batched runner
    ray_executor.py  the same runs as Ray tasks on a cluster (trials --executor ray)
    stats.py     completion times, U tests, paired tests, the Table I rows and stats.json
    figures.py   the Fig. 5 analogue and the boxplots
    report.py    table.md, table.csv, report.md and report(), which writes them all
"""

# The modules other packages and the benchmarks may import (tests/test_api.py checks that they
# import no others); naming them here imports nothing.
__all__ = ["execute", "grid", "ray_executor", "report", "stats", "store"]
