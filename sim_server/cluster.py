"""``handover eval --ray ADDRESS``: the same episodes as Ray tasks on an existing Ray cluster.

Each task runs one whole episode (:func:`sim_server.evaluate.run_episode`: its own router,
sim and services) on whichever node Ray gives it, asking for ``CORES_PER_EPISODE`` CPUs, so a
cluster runs as many at once as its CPUs allow; no scheduler of our own. The results come back
in seed order, the same JSON as ``--jobs``; each task reports its progress through a Ray queue
to the same progress line. Ray is an optional extra: ``pip install 'youbot-handover[cluster]'``.

``ADDRESS`` is what ``ray.init(address=...)`` takes: ``auto`` (the cluster this machine has
joined, ``ray start --address HEAD:6379``), ``ray://HEAD:10001`` (Ray Client), or ``local``
to start a Ray of this machine's own for the run. Every node needs the project installed (the
same lock) and the EGL libraries; nothing else is shared but the task's arguments.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Sequence

from .evaluate import CORES_PER_EPISODE, EpisodeRun, EvalConfig, ProgressLine, run_episode


def _import_ray():
    try:
        import ray
    except ImportError:
        raise SystemExit("handover eval --ray: Ray is not installed; install the cluster extra: "
                         "pip install 'youbot-handover[cluster]'") from None
    return ray


def _episode_task(seed: int, config: EvalConfig, progress_queue) -> EpisodeRun:
    """One episode on a Ray worker; progress goes back through ``progress_queue``."""
    from ray.util.queue import Full

    def progress(s: int, text: str) -> None:
        try:
            progress_queue.put_nowait((s, text))
        except Full:
            pass  # the driver is behind: this progress update is not worth waiting for

    return run_episode(seed, config, progress=progress)


def run_on_ray(seeds: Sequence[int], config: EvalConfig, address: str, line: ProgressLine,
               stop: threading.Event) -> list[EpisodeRun]:
    """Every seed's episode as a Ray task; the finished ones (all, unless ``stop`` is set).

    Uses the Ray this process has already initialised, else ``ray.init(address)``."""
    ray = _import_ray()
    from ray.util.queue import Empty, Queue

    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=os.cpu_count(), include_dashboard=False)
        else:
            ray.init(address=address)
    queue = Queue(maxsize=1000)
    task = ray.remote(num_cpus=CORES_PER_EPISODE, max_retries=0)(_episode_task)
    pending = {task.remote(seed, config, queue): seed for seed in seeds}
    runs: list[EpisodeRun] = []
    try:
        while pending:
            if stop.is_set():
                for ref in pending:
                    ray.cancel(ref)  # KeyboardInterrupt in the task: its children are stopped
                break
            done, _ = ray.wait(list(pending), num_returns=1, timeout=0.5)
            while True:
                try:
                    line.update(*queue.get_nowait())
                except Empty:
                    break
            for ref in done:
                pending.pop(ref)
                run = ray.get(ref)
                runs.append(run)
                line.done(run)
    finally:
        ray.kill(queue.actor)
    return runs
