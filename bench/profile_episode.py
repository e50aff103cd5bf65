"""Where one headless lockstep episode spends its wall time, per process and per stage.

Runs ``handover eval`` on one seed with every child under cProfile (``HANDOVER_PROFILE_DIR``,
:mod:`handover.profiling`), then prints, per process, its CPU seconds (cProfile's overhead
included: read the shares, not the absolute figures) and the stages that took them: physics
steps, camera renders, laser ray casts, encoding, Zenoh puts, waiting (the lockstep wait for
acks or for the next message), perception, servo, arm. The eval process itself holds the
router and the judge: its CPU (all threads) is measured by ``getrusage``.

    python bench/profile_episode.py --seed 6 --sim-seconds 40 [--camera-size 640x480] [--top 12]
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import pathlib
import pstats
import resource
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from handover.profiling import ENV_VAR  # noqa: E402
from sim_server.evaluate import evaluate  # noqa: E402

STAGES: tuple[tuple[str, tuple[str, ...]], ...] = (
    # (stage, substrings of "file:function" whose own time counts to it), first match wins
    ("physics step", ("stepSimulation",)),
    ("camera render", ("getCameraImage",)),
    ("laser ray casts", ("rayTestBatch",)),
    ("other pybullet", ("pybullet",)),
    ("waiting (queue, acks, sleep)", ("acquire", "sleep", "wait", "select", "poll'")),
    ("Zenoh put", ("put", "declare_", "zenoh")),
    ("encode / decode", ("codec.py", "pydantic", "json", "tobytes", "frombuffer",
                         "model_dump", "model_validate")),
    ("sim: sensors in Python", ("sim_server/render.py", "sim_server/laser.py",
                                "sim_server/simulation.py", "sim_server/robot.py")),
    ("perception", ("services/perception", "cv2", "zxing", "zbar")),
    ("servo", ("services/servo",)),
    ("arm", ("services/arm",)),
    ("numpy", ("numpy", "ndarray", "method 'reduce'", "built-in method numpy")),
)


def stage_of(key: tuple[str, int, str]) -> str:
    name = f"{key[0]}:{key[2]}"
    for stage, needles in STAGES:
        if any(n in name for n in needles):
            return stage
    return "other Python"


def summarise(prof: str, top: int) -> tuple[dict[str, float], list[tuple[float, str]]]:
    st = pstats.Stats(prof)
    stages: dict[str, float] = {}
    funcs = []
    for key, (_cc, _nc, tt, _ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
        stages[stage_of(key)] = stages.get(stage_of(key), 0.0) + tt
        funcs.append((tt, f"{pathlib.Path(key[0]).name}:{key[1]} {key[2]}"))
    funcs.sort(reverse=True)
    return stages, funcs[:top]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=6)
    p.add_argument("--sim-seconds", type=float, default=40.0)
    p.add_argument("--camera-size", default="320x240")
    p.add_argument("--top", type=int, default=8, help="functions listed per process")
    args = p.parse_args()
    out = tempfile.mkdtemp(prefix="handover-profile-")
    os.environ[ENV_VAR] = out
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.monotonic()
    (episode,) = evaluate([args.seed], max_sim_time_s=args.sim_seconds,
                          camera_size=args.camera_size)
    wall = time.monotonic() - t0
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    del os.environ[ENV_VAR]
    eval_cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    print(f"seed {args.seed}, {episode.sim_time_s:.1f} s of sim time at {args.camera_size} in "
          f"{wall:.1f} s of wall time (RTF {episode.sim_time_s / wall:.2f} under cProfile); "
          f"profiles in {out}")
    rows = []
    for meta_path in sorted(glob.glob(os.path.join(out, "*.json"))):
        with open(meta_path) as f:
            meta = json.load(f)
        stages, funcs = summarise(meta_path.removesuffix(".json") + ".prof", args.top)
        rows.append((meta, stages, funcs))
    total_cpu = eval_cpu + sum(meta["cpu_s"] for meta, _, _ in rows)
    print(f"\nCPU seconds per process (all processes: {total_cpu:.1f} s, "
          f"{total_cpu / wall:.2f} cores busy on average)")
    print(f"  {'eval (router, judge; all threads)':<36} {eval_cpu:7.1f}")
    for meta, _, _ in rows:
        print(f"  {meta['label']:<36} {meta['cpu_s']:7.1f}")
    names = [s for s, _ in STAGES] + ["other Python"]
    print("\nMain-thread time per stage, s (cProfile, wall time of the main thread)")
    header = f"  {'stage':<30}" + "".join(f"{meta['label'][:14]:>15}" for meta, _, _ in rows)
    print(header)
    for name in names:
        vals = [stages.get(name, 0.0) for _, stages, _ in rows]
        if any(v >= 0.05 for v in vals):
            print(f"  {name:<30}" + "".join(f"{v:15.1f}" for v in vals))
    for meta, _, funcs in rows:
        print(f"\n{meta['label']}: top functions by own time (s)")
        for tt, name in funcs:
            print(f"  {tt:7.2f}  {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
