"""Throw-away loop smoke of session 17: DualManip on the toy task with and without the part-coverage check
(`TrackerConfig.min_part_coverage`), the same seeds, through `dualmanip bench` in this process.

    MUJOCO_GL=egl python results/dm_s17/loop_gate.py gate OUT [--setting S --trials N]
    MUJOCO_GL=egl python results/dm_s17/loop_gate.py nogate OUT [...]
"""

from __future__ import annotations

import dataclasses
import sys

from dualmanip.geometric import tracker

variant, out, *rest = sys.argv[1:]
if variant == "nogate":  # the dataclass's own default, replaced before any config is built
    names = [f.name for f in dataclasses.fields(tracker.TrackerConfig)]
    defaults = list(tracker.TrackerConfig.__init__.__defaults__)  # type: ignore[misc]
    defaults[names.index("min_part_coverage")] = None
    tracker.TrackerConfig.__init__.__defaults__ = tuple(defaults)  # type: ignore[misc]
    assert tracker.TrackerConfig().min_part_coverage is None
from dualmanip.cli import main  # noqa: E402

sys.argv = [
    "dualmanip",
    "bench",
    "--task",
    "toy-positioning",
    "--method",
    "dualmanip",
    "--workers",
    "1",
    "--out",
    out,
    *rest,
]
main()
