"""CPU seconds of one `stl2gcode` slice spent in ordering, travel planning, layer emission and the estimate.

Runs the command line in this process (run it serial: STL2GCODE_JOBS=1) with timers around
`gcodegen.regions._order_layer` (ordering), `gcodegen.travel.LayerTravel.plan_all`, `gcodegen.writer._prepare_row`,
`gcodegen.writer._emit_layer` and `gcodegen.estimate.estimate_gcode`, and prints them with the
process's total CPU time. Each timer counts the CPU of the thread it runs in (time.thread_time): the
writer plans a layer's travels in a thread of its own while it writes the layer before, so
`_emit_layer` no longer includes plan_all (before that change, it did).

    STL2GCODE_JOBS=1 PYTHONPATH=. python bench/emit_split.py PART.stl -o OUT.gcode [stl2gcode options]
"""

from __future__ import annotations

import collections
import sys
import time

import gcodegen.estimate as estimate
import gcodegen.regions as regions
import gcodegen.travel as travel
import gcodegen.writer as writer

SPENT: collections.Counter = collections.Counter()


def timed(owner, name: str, label: str) -> None:
    """Replace owner.name by a wrapper adding its thread's CPU seconds to SPENT[label]."""
    inner = getattr(owner, name)

    def wrapper(*args, **kwargs):
        start = time.thread_time()
        try:
            return inner(*args, **kwargs)
        finally:
            SPENT[label] += time.thread_time() - start

    setattr(owner, name, wrapper)


def main(argv: list[str]) -> int:
    timed(regions, "_order_layer", "_order_layer")
    timed(travel.LayerTravel, "plan_all", "plan_all")
    timed(writer, "_prepare_row", "_prepare_row")
    timed(writer, "_emit_layer", "_emit_layer")
    timed(estimate, "estimate_gcode", "estimate_gcode")
    from plugin.cli import main as cli_main

    start = time.process_time()
    try:
        code = cli_main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    parts = ", ".join(f"{k} {v:.2f} s" for k, v in SPENT.items())
    print(f"CPU: {parts}; whole process {time.process_time() - start:.2f} s")
    return code or 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
