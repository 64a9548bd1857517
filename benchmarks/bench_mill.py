"""Speed of the mill's entrance cycle: ten cycles (two with ``--quick``) of the PI alone on the
realistic rig, one CasADi graph over time compiled with the JIT.

Reported: the compile time of the graph, the best of three warm runs (the machine may be shared)
and the real-time factor (simulated over wall-clock time) with the default error control over the
mill's RK4 step (:data:`pgnn_casadi.closed_loop.MILL_MAX_STEP`, 0.25 ms) and over the rig's default
0.125 ms.

Goal (reported, not asserted): >= 50x real time.
"""

from __future__ import annotations

import time
from typing import Any

from pgnn_casadi.closed_loop import MILL_MAX_STEP, MillScoring, mill_study
from pgnn_casadi.plant import load_mill
from pgnn_casadi.sim import SimulationSettings

__all__ = ["run"]

GOAL = 50.0


def run(quick: bool) -> dict[str, Any]:
    cycles = 2 if quick else 10
    mill = load_mill("mill")
    out: dict[str, Any] = {"benchmark": "mill", "cycles": cycles, "goal_realtime_factor": GOAL, "variants": {}}
    for label, step in (("mill_step_0.25ms", MILL_MAX_STEP), ("rig_step_0.125ms", 1.25e-4)):
        t0 = time.perf_counter()
        st = mill_study(
            mill,
            {"PI": None},
            seeds=(5, 5, 5, 5),
            cycles=cycles,
            scoring=MillScoring(),
            settings=SimulationSettings(jit=True, max_step=step),
        )
        total = time.perf_counter() - t0
        runs = st.runs["PI"]
        warm = min(r.wall_time for r in runs[1:])
        out["variants"][label] = {
            "compile_s": runs[0].build_time,
            "sim_s": runs[0].sim_time,
            "wall_s": warm,
            "realtime_factor": runs[0].sim_time / warm,
            "total_s": total,
        }
        print(f"{label}: compile {runs[0].build_time:.1f} s, best warm run {warm:.2f} s for {runs[0].sim_time:.1f} s")
    out["realtime_factor"] = out["variants"]["mill_step_0.25ms"]["realtime_factor"]
    out["goal_met"] = out["realtime_factor"] >= GOAL
    return out
