"""Run ``python -m agent`` counting the Python-level calls of every steady-flight tick (bench_agent.py).

``python benchmarks/_count_calls.py OUT.json AGENT-ARGS...``: the agent runs as usual; from the tick its
phase clock starts timing (100 ticks after the mission start) until the end, every tick's calls are
counted with ``sys.setprofile`` (Python functions and C functions called from Python) and written to
OUT.json on exit: ``{"ticks": n, "calls_per_tick": c, "by_function": {name: calls per tick}}``. On a
VM whose caches are cold at every wake-up, the number of calls is a better measure of a tick's cost
than warm micro-timings. The counts include the sleep between phases' end and the next tick: none.
"""

from __future__ import annotations

import atexit
import json
import sys
from collections import Counter
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from agent import phases  # noqa: E402


def main() -> int:
    out_path = Path(sys.argv[1])
    counts: Counter[str] = Counter()
    state = {"ticks": 0}

    def prof(frame: Any, event: str, arg: Any) -> None:
        if event == "call":
            co = frame.f_code
            counts[f"{Path(co.co_filename).name}:{co.co_firstlineno}({co.co_name})"] += 1
        elif event == "c_call":
            counts[f"~({getattr(arg, '__qualname__', repr(arg))})"] += 1

    orig_begin, orig_mark = phases.PhaseClock.begin, phases.PhaseClock.mark

    def begin(self: phases.PhaseClock) -> bool:
        on = orig_begin(self)
        if self.ticks > self._skip > 0:
            state["ticks"] += 1
            sys.setprofile(prof)
            return True  # the loop then calls mark() every tick, "send" ending the count
        return on

    def mark(self: phases.PhaseClock, phase: str) -> None:
        if phase == "send":
            sys.setprofile(None)
        orig_mark(self, phase)

    phases.PhaseClock.begin = begin  # type: ignore[method-assign]
    phases.PhaseClock.mark = mark  # type: ignore[method-assign]

    def dump() -> None:
        n = max(1, state["ticks"])
        doc = {
            "ticks": state["ticks"],
            "calls_per_tick": sum(counts.values()) / n,
            "by_function": {k: v / n for k, v in counts.most_common()},
        }
        out_path.write_text(json.dumps(doc, indent=1))

    atexit.register(dump)
    from agent.cli import main as agent_main

    sys.argv = ["agent", *sys.argv[2:]]
    return agent_main()


if __name__ == "__main__":
    raise SystemExit(main())
