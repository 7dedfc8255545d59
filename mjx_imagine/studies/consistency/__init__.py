"""Sect. IV, "physics inconsistency", rebuilt: do the same motor rates from the same state move the
robot the same way every time?

    python -m mjx_imagine.consistency --out results/consistency [--trials 20 --repeats 100
        --backends cpu,mjx --modes full,partial,perturbed --seed 0 --terrain rectangles]

The paper's experiment: `trials` rate vectors (uniform in [-6, 6]^4), each repeated `repeats` times
for one second (50 frames) from one start state, recording per frame the chassis pose (x, z, pitch),
the four limb angles and, per limb, the number of contact points. The start state is the robot settled
in front of the terrain's first obstacle and then moved by random one-second moves until a limb
touches an obstacle, so contacts matter.

Reset modes, i.e. what is restored before each repeat:
- full: the complete integration state (mj_setState with mjSTATE_INTEGRATION: time, qpos, qvel, act,
  the solver's warm start, ctrl, applied forces), as the project's imagination does;
- partial: only qpos and qvel, written into a data object that keeps running, so the solver's warm
  start (qacc_warmstart) and every other internal stay as the previous repeat left them: MuJoCo's
  analogue of PyMunk's retained caches;
- perturbed: the full state with every qpos nudged by up to 1e-7 (about float32 round-off of the
  robot's coordinates): how strongly one second of contact dynamics amplifies a tiny difference.
In every mode repeat 0 starts from the exact full state, so repeat 0 is the same simulation in all.

Backends: cpu (float64 C MuJoCo, stepped here one step at a time; with its Newton solver and, for
comparison, PGS, an iterative impulse solver like PyMunk's, --cpu-solvers) and mjx (float32 JAX, the
trials as one vmapped batch per repeat); on an accelerator mjx runs twice to compare run to run. The
same inputs on both backends give the imagination's numerical gap to the C engine. Every physics step
also goes through mjx_imagine.physics.guards, and the trips are counted.

Also measured (--sweep-moves): how the motors' force range changes mobility and stability (see
physics/guards.py, which documents the chosen 30 N m).

Files written to DIR (only these): summary.json, summary.md, fig4_boxplots.png,
fig4_spread_vs_rates.png, fig4_limb_angles.png, fig4_contacts.png, fig_gap.png.

The modules, each of one concern: scene.py (the cropped terrain, the model, the start state, the
rates), runs.py (the repeats on each backend and reset mode), analysis.py (the statistics of trials,
runs and the gap between backends; the force range sweep), figures.py, report.py (the plain-words
answers and summary.md), study.py (StudyConfig and study(): every run, the summary, the files)
and options.py (the choices by name, for the command line).
The command line is mjx_imagine/cli/consistency.py.
"""

# The modules other packages and the benchmarks may import (tests/test_api.py checks that they
# import no others); naming them here imports nothing.
__all__ = ["options", "runs", "scene", "study"]
