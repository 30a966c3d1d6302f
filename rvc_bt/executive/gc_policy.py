"""Python garbage collection kept off the frame → command path of the executive loop.

CPython's automatic collector runs whenever enough objects were allocated, i.e. in the middle of whatever
runs then: the tip tracker, the MPC, or a Zenoh callback. A full (generation 2) pass over a heap that holds
torch, Pinocchio and the tree took 30–140 ms here. `TickGc` moves that work to where it costs nothing: the
start-up heap is frozen (`gc.freeze`, never scanned again), automatic collection is off for the run, and
`after_command()` — called once the tick's command is out — runs exactly the collection the automatic
policy would have run by now. Cyclic garbage is still collected every few ticks; only its timing changes.
"""

from __future__ import annotations

import gc
from types import TracebackType


class TickGc:
    """Context manager for one executive run: freeze the start-up heap, collect only between ticks.

    Nested or repeated use is safe: on exit the frozen objects go back to the oldest generation (so a
    process that runs many trials can free them) and automatic collection is restored as it was.
    """

    def __init__(self) -> None:
        self._was_enabled = True
        self._active = False
        self.collections = [0, 0, 0]  # per generation, run by `after_command`

    def __enter__(self) -> TickGc:
        self._was_enabled = gc.isenabled()
        gc.disable()
        gc.collect()  # start-up garbage goes now, not in the first ticks
        gc.freeze()
        self._active = True
        return self

    def after_command(self) -> int | None:
        """Run the collection automatic GC would have run by now (none, young, middle or full); blocks.

        Returns the generation collected, or None. Call it only where a pause delays nothing that waits:
        after the tick's command was published.
        """
        if not self._active:
            return None
        t0, t1, t2 = gc.get_threshold()
        c0, c1, c2 = gc.get_count()
        if t0 <= 0 or c0 <= t0:
            return None
        # Oldest generation over its threshold first, as CPython's collect_generations does.
        generation = 2 if c2 > t2 else 1 if c1 > t1 else 0
        gc.collect(generation)
        self.collections[generation] += 1
        return generation

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._active = False
        gc.unfreeze()
        if self._was_enabled:
            gc.enable()
