"""Profile a whole process with cProfile when ``HANDOVER_PROFILE_DIR`` is set.

``python -m handover ...`` (every child of ``handover up`` and ``handover eval``) checks the
variable; when it names a directory, the command runs under :mod:`cProfile` and, when it
returns (SIGTERM sets the stop event, so a stopped child returns too), the statistics go to
``<dir>/<command>-<robot>-<pid>.prof`` with the process's CPU and wall seconds beside them in a
``.json`` file. ``bench/profile_episode.py`` reads them back.
"""

from __future__ import annotations

import cProfile
import json
import os
import time
from collections.abc import Callable, Sequence

ENV_VAR = "HANDOVER_PROFILE_DIR"


def process_label(argv: Sequence[str]) -> str:
    """'sim', 'servo-youbot1', ... from a ``handover`` argument list."""
    command = argv[0] if argv else "handover"
    robot = next((argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--robot"), None)
    return f"{command}-{robot}" if robot else command


def profiled(main: Callable[[], int], directory: str, argv: Sequence[str]) -> int:
    """Run ``main()`` under cProfile; write its statistics into ``directory``."""
    os.makedirs(directory, exist_ok=True)
    stem = os.path.join(directory, f"{process_label(argv)}-{os.getpid()}")
    profile = cProfile.Profile()
    wall0, cpu0 = time.monotonic(), time.process_time()
    try:
        return profile.runcall(main)
    finally:
        profile.dump_stats(stem + ".prof")
        with open(stem + ".json", "w") as f:
            json.dump({"label": process_label(argv), "pid": os.getpid(),
                       "wall_s": time.monotonic() - wall0,
                       "cpu_s": time.process_time() - cpu0}, f)
