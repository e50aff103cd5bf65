"""Loop latency: from a camera frame to the wheel command that answers it (realtime mode).

Runs `handover up --headless` (realtime, the six services) and watches youbot1's keys from a
client session: for each camera frame, the wall time from the frame's arrival to the arrival of
its perception result, and to the first `base/cmd` after that result (the servo acts at the
next control tick). Prints median and 90th percentile in ms.

    python bench/bench_loop_latency.py --seconds 40
"""

from __future__ import annotations

import argparse
import pathlib
import queue
import signal
import statistics
import subprocess
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from handover.access import credentials  # noqa: E402
from handover.router import free_loopback_endpoint  # noqa: E402
from protocol import codec  # noqa: E402
from protocol import messages as m  # noqa: E402
from protocol.session import ZenohSettings, open_session  # noqa: E402


def pct(values: list[float], q: float) -> float:
    return sorted(values)[min(len(values) - 1, int(q * len(values)))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=40.0, help="wall seconds to measure")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    endpoint = free_loopback_endpoint()
    root = pathlib.Path(__file__).resolve().parents[1]
    up = subprocess.Popen([sys.executable, "-m", "handover", "up", "--headless", "--listen",
                           endpoint, "--seed", str(args.seed)], cwd=root,
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    events: queue.Queue[tuple[float, str, float]] = queue.Queue()
    try:
        with open_session(ZenohSettings(connect=(endpoint,), connect_timeout_s=30,
                                        **credentials("observer"))) as session:
            def on(sample) -> None:
                now = time.perf_counter()
                key = str(sample.key_expr)
                if key == "coop/youbot1/camera/rgb":
                    stamp = codec.decode(m.ImageHeader, sample.attachment.to_bytes()).stamp
                    events.put((now, "frame", stamp))
                elif key == "coop/youbot1/perception/object":
                    events.put((now, "result", codec.decode_sample(m.PerceptionObject,
                                                                   sample).stamp))
                elif key == "coop/youbot1/base/cmd":
                    events.put((now, "cmd", 0.0))

            session.declare_subscriber("coop/youbot1/**", on)
            time.sleep(args.seconds)
    finally:
        up.send_signal(signal.SIGINT)
        up.wait(60)
    frames: dict[float, float] = {}
    results: dict[float, float] = {}
    to_result, to_cmd = [], []
    waiting: list[float] = []
    while not events.empty():
        t, kind, stamp = events.get()
        if kind == "frame":
            frames[stamp] = t
        elif kind == "result" and stamp in frames:
            results[stamp] = t
            to_result.append(t - frames[stamp])
            waiting.append(stamp)
        elif kind == "cmd":
            for stamp in waiting:
                to_cmd.append(t - frames[stamp])
            waiting = []
    if not to_cmd:
        raise SystemExit("no frame was answered: is the system running?")
    print(f"youbot1 loop latency over {len(to_cmd)} frames ({args.seconds:g} s, realtime), ms")
    print(f"{'stage':<36} {'median':>8} {'p90':>8}")
    for name, values in (("frame -> perception result", to_result),
                         ("frame -> wheel command", to_cmd)):
        print(f"{name:<36} {1e3 * statistics.median(values):8.1f} {1e3 * pct(values, 0.9):8.1f}")


if __name__ == "__main__":
    main()
