"""Favourite motions: a small memory of the rate vectors that moved the real robot furthest.

The paper closes by suggesting that robots "would benefit from storing favorite motions" (its graph
memory of every angle proved impractical). This one is small and practical: the K rate vectors with
the largest real chassis dx seen so far. The planner seeds them into the first generation of every
planning cycle, so a motion that worked is always re-imagined from the robot's new state; it wins
only if the imagination says it still works from there.

    memory = Memory(4)
    memory.remember(rates, real_dx)       # after every planned real move; rates: (4,)
    seeds = memory.seeds()                # (k, 4), k <= 4, best first
    memory.save("runs/x/memory.json")     # carried to a later run with --memory-file
    memory = Memory.load("runs/x/memory.json")

A memory file is small JSON:

    {"format": "mjx_imagine.memory/1", "capacity": 4,
     "entries": [{"rates": [1.4, -1.4, 6.0, 5.8], "real_dx": 0.78}, ...]}
"""

from __future__ import annotations

import math
import pathlib

import numpy as np

from mjx_imagine.constants import N_MOTORS, RATE_LIMIT
from mjx_imagine.errors import MemoryFileError
from mjx_imagine.io import read_json, write_json

FORMAT = "mjx_imagine.memory/1"
MAX_CAPACITY = 1024  # far above any population the planner uses; keeps a memory file small


def _capacity(value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or \
            not 1 <= value <= MAX_CAPACITY:
        raise ValueError(f"memory capacity must be an integer in [1, {MAX_CAPACITY}], got {value!r}")
    return int(value)


def _rates(rates) -> np.ndarray:
    """(4,) float64 rates in [-6, 6], rounded to float32 (the precision the searches work in)."""
    try:
        r = np.asarray(rates, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):  # an int too large for a float overflows
        raise ValueError(f"rates must be {N_MOTORS} numbers, got {rates!r:.80}") from None
    if r.shape != (N_MOTORS,):
        raise ValueError(f"rates must have shape ({N_MOTORS},), got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("rates must be finite")
    if np.any(np.abs(r) > RATE_LIMIT):
        raise ValueError(f"rates must lie in [-{RATE_LIMIT}, {RATE_LIMIT}], got {r.tolist()}")
    # Two rate vectors that agree in float32 are the same candidate to the search, so they are one
    # memory entry.
    return r.astype(np.float32).astype(np.float64)


def _dx(real_dx) -> float:
    if isinstance(real_dx, bool):
        raise ValueError(f"real_dx must be a finite number, got {real_dx!r}")
    try:
        dx = float(real_dx)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"real_dx must be a finite number, got {real_dx!r:.60}") from None
    if not math.isfinite(dx):
        raise ValueError(f"real_dx must be a finite number, got {real_dx!r}")
    return dx


class Memory:
    """The K best-performing rate vectors seen so far, ranked by the real dx they achieved.

    entries: optional (rates (4,), real_dx) pairs to start from (validated; the best K are kept)."""

    def __init__(self, capacity: int, entries=()):
        self.capacity = _capacity(capacity)
        self._entries: list[tuple[np.ndarray, float]] = []  # best first, never longer than capacity
        for rates, real_dx in entries:
            self.remember(rates, real_dx)

    def __len__(self) -> int:
        return len(self._entries)

    def __eq__(self, other) -> bool:
        if not isinstance(other, Memory):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __repr__(self) -> str:
        best = f", best dx {self._entries[0][1]:+.3f} m" if self._entries else ""
        return f"Memory(capacity={self.capacity}, {len(self)} entries{best})"

    @property
    def entries(self) -> list[tuple[np.ndarray, float]]:
        """(rates (4,), real_dx) pairs, best first (copies)."""
        return [(r.copy(), dx) for r, dx in self._entries]

    def seeds(self) -> np.ndarray:
        """(k, 4) remembered rates, best first; k <= capacity (k = 0 while nothing is remembered)."""
        if not self._entries:
            return np.zeros((0, N_MOTORS))
        return np.stack([r for r, _ in self._entries])

    def remember(self, rates, real_dx) -> bool:
        """Offers a real move: rates (4,) executed for one second, real_dx (m) the chassis moved.

        Identical rates are one entry holding the best dx they achieved. Returns whether the move is
        now in the memory. Raises ValueError for rates out of [-6, 6], a wrong shape or non-finite
        values."""
        r, dx = _rates(rates), _dx(real_dx)
        for i, (known, known_dx) in enumerate(self._entries):
            if np.array_equal(known, r):
                if dx <= known_dx:
                    return True
                del self._entries[i]
                break
        # Stable: among equal dx the earlier memory ranks first.
        at = next((i for i, (_, d) in enumerate(self._entries) if dx > d), len(self._entries))
        if at >= self.capacity:
            return False
        self._entries.insert(at, (r, dx))
        del self._entries[self.capacity:]
        return True

    # --------------------------------------------------------------------------------------------
    # Files

    def to_dict(self) -> dict:
        return {"format": FORMAT, "capacity": self.capacity,
                "entries": [{"rates": [float(v) for v in r], "real_dx": dx}
                            for r, dx in self._entries]}

    @classmethod
    def from_dict(cls, d, capacity: int | None = None) -> "Memory":
        """Validates a parsed memory file; raises ValueError naming the first problem.

        capacity: None keeps the file's; a smaller one keeps the file's best entries."""
        if not isinstance(d, dict):
            raise ValueError("a memory file must hold a JSON object")
        if d.get("format", FORMAT) != FORMAT:
            raise ValueError(f"unknown memory format {d.get('format')!r:.60} (expected {FORMAT!r})")
        missing = [k for k in ("capacity", "entries") if k not in d]
        if missing:
            raise ValueError(f"memory is missing {', '.join(missing)}")
        file_capacity = _capacity(d["capacity"])
        entries = d["entries"]
        if not isinstance(entries, list):
            raise ValueError("entries must be a list")
        if len(entries) > file_capacity:
            raise ValueError(f"{len(entries)} entries exceed the capacity {file_capacity}")
        pairs = []
        for i, e in enumerate(entries):
            if not isinstance(e, dict) or "rates" not in e or "real_dx" not in e:
                raise ValueError(f"entry {i} must be an object with rates and real_dx")
            rates = e["rates"]
            if not isinstance(rates, list) or len(rates) != N_MOTORS or \
                    any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in rates):
                raise ValueError(f"entry {i}: rates must be a list of {N_MOTORS} numbers, got {rates!r:.80}")
            try:
                pairs.append((_rates(rates), _dx(e["real_dx"])))
            except ValueError as err:
                raise ValueError(f"entry {i}: {err}") from None
        return cls(file_capacity if capacity is None else capacity, pairs)

    def save(self, path) -> pathlib.Path:
        """Writes the memory as small JSON, atomically (a reader never sees half a file)."""
        path = pathlib.Path(path)
        write_json(path, self.to_dict())
        return path

    @classmethod
    def load(cls, path, capacity: int | None = None) -> "Memory":
        """Reads a memory file; raises MemoryFileError (an InputError: exit 2) with one clear line
        for a missing, unreadable or malformed file or a bad capacity. capacity=None keeps the
        file's."""
        path = pathlib.Path(path)
        d = read_json(path, "memory", MemoryFileError)
        try:
            return cls.from_dict(d, capacity)
        except ValueError as e:
            raise MemoryFileError(f"memory file {str(path)!r}: {e}") from None
