"""The recorder (``engine.record_hz``): OEM poses for trajectories.csv, and progress lines.

Reads the OEMs' observed positions and the patterns' headings; writes nothing
that another module reads. Runs during stage moves too.
"""

from __future__ import annotations

import sys

from twin.state import LoopState


class Recorder:
    name = "recorder"

    def __init__(self, state: LoopState, progress: bool) -> None:
        self.state = state
        self.progress = progress

    def step(self, now_s: float) -> None:
        state = self.state
        if not state.ready:
            return
        t = round(now_s, 6)
        for i in range(state.movers.n_oems):
            x, y = state.oem_xy[i]
            state.trajectory_rows.append((t, i, float(x), float(y), float(state.movers.theta[i])))
        engine = state.scenario.engine
        if self.progress and engine.progress_every_s > 0:
            every = engine.progress_every_s
            if int(now_s / every) != int((now_s - 1.0 / engine.record_hz) / every):
                done = sum(not task.active for task in state.tasks)
                print(f"  t={now_s:7.1f} s  finished {done}/{len(state.tasks)}", file=sys.stderr)
