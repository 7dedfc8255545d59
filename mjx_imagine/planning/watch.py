"""What a watcher of a run is told while the robot plans: the hook behind `plan --live`.

    record = run_episode(terrain, config, watch=my_watch)     # run_pipelined takes it too

A watch is any object with these methods, each called on the planner's thread (Watch below does
nothing, to subclass). They must return quickly: a watch that does heavy work slows the run.
- between(moves): before every move, `moves` recorded so far; it may block (a pause), and a
  KeyboardInterrupt raised while it blocks stops the run as Ctrl-C does;
- imagined(rates, result): after each generation of a cycle on the backends that run a cycle
  generation by generation (cpu; fused on Warp's CPU device): the (p, 4) rates and the Imagined
  they gave, frames included (recorded only because a watch is there: free on the cpu backend);
- cycled(cycle, state): a planning cycle ended, planned from `state` (every backend);
- moved(move, frames, cycle): a real move was recorded (the run.json dict, which the watch may
  extend), frames (50, nq) its 50 Hz qpos, cycle the Cycle it executed (None: recovery, reverse);
- ended(record): the run's record is made; the watch may add to it.
Without a watch (the default) the planner records and imagines nothing more.
"""

from __future__ import annotations


class Watch:
    """A watch that ignores everything: subclass it and override what you need."""

    def between(self, moves: int) -> None:
        pass

    def imagined(self, rates, result) -> None:
        pass

    def cycled(self, cycle, state) -> None:
        pass

    def moved(self, move: dict, frames, cycle) -> None:
        pass

    def ended(self, record: dict) -> None:
        pass
