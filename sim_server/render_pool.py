"""The two cameras rendered in parallel, each by a process of its own, beside the physics.

The camera render is most of the sim's cost (bench/profile_episode.py: about 16 ms per
320 x 240 frame with EGL on Mesa's software rasteriser, two frames per camera tick) and
pybullet renders on the thread that calls it. A :class:`RenderPool` keeps one worker process
per camera, each with a replica of the episode's world built by the same code
(:class:`~sim_server.simulation.Simulation` of the same configuration and seed, never
stepped). For a frame the sim sends the pose of every movable body and every joint position
(:func:`scene_state`) and the camera's optical frame; the worker poses its replica exactly so
and renders with the same :func:`~sim_server.render.render_camera` the sim would call itself,
so the images are those of an in-process render (a test compares them pixel for pixel) and a
lockstep run stays a function of its seed. While the workers render, the sim computes the rest
of the tick (joint states, odometry, truth, the laser scan).
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Sequence

import numpy as np
import pybullet as p

from .config import SimConfig

BodyState = tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]
"""(base position m, base orientation xyzw, joint positions rad/m) of one body."""


def scene_state(client: int, body_ids: Sequence[int]) -> list[BodyState]:
    """Every listed body's base pose and joint positions, as a render needs them."""
    out = []
    for b in body_ids:
        pos, orn = p.getBasePositionAndOrientation(b, physicsClientId=client)
        n = p.getNumJoints(b, physicsClientId=client)
        q = tuple(s[0] for s in p.getJointStates(b, range(n), physicsClientId=client)) if n \
            else ()
        out.append((tuple(pos), tuple(orn), q))
    return out


def pose_scene(client: int, body_ids: Sequence[int], state: Sequence[BodyState]) -> None:
    """Put every listed body where ``state`` says (a replica's bodies, in the same order)."""
    for b, (pos, orn, q) in zip(body_ids, state, strict=True):
        p.resetBasePositionAndOrientation(b, pos, orn, physicsClientId=client)
        for j, qj in enumerate(q):
            p.resetJointState(b, j, qj, 0.0, physicsClientId=client)


def _worker(conn, config_json: str, robot: str) -> None:
    from . import render
    from .simulation import Simulation

    sim = Simulation(SimConfig.model_validate_json(config_json))
    try:
        while True:
            msg = conn.recv()
            if msg[0] == "reset":
                sim.reset(msg[1])
                conn.send(("ok", None))
            elif msg[0] == "render":
                _, state, position, R = msg
                pose_scene(sim.client, sim.movable_body_ids(), state)
                rgb, depth = render.render_camera(sim.client, sim.renderer, position, R,
                                                  sim.camera_specs[robot])
                conn.send_bytes(rgb.tobytes())
                conn.send_bytes(depth.tobytes())
            else:
                break
    except (EOFError, KeyboardInterrupt):
        pass
    finally:
        sim.close()


class RenderPool:
    """One render process per camera of ``robots`` for a sim of ``config`` (see module doc)."""

    def __init__(self, config: SimConfig, robots: Sequence[str]) -> None:
        ctx = mp.get_context("spawn")  # a fresh interpreter: no pybullet state inherited
        worker_config = config.model_copy(update={"laser_hz": 0.0, "render_processes": False})
        self._conns = {}
        self._procs = []
        for robot in robots:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, worker_config.model_dump_json(),
                                                     robot),
                               name=f"render-{robot}", daemon=True)
            proc.start()
            child.close()
            self._conns[robot] = parent
            self._procs.append(proc)
        self._shape = {r: (config.camera_height_px, config.camera_width_px) for r in robots}
        self.seed = config.seed
        self.waiting: set[str] = set()
        """The cameras whose frame was submitted and not yet collected."""

    def reset(self, seed: int) -> None:
        """Build every replica anew for ``seed`` (as the sim's :meth:`Simulation.reset`)."""
        for conn in self._conns.values():
            conn.send(("reset", seed))
        for conn in self._conns.values():
            self._recv(conn)
        self.seed = seed

    def submit(self, robot: str, state: list[BodyState], position_w: np.ndarray,
               R_w_optical: np.ndarray) -> None:
        """Start rendering ``robot``'s camera at its optical frame in the scene ``state``."""
        self._conns[robot].send(("render", state, np.asarray(position_w, float),
                                 np.asarray(R_w_optical, float)))
        self.waiting.add(robot)

    def result(self, robot: str) -> tuple[np.ndarray, np.ndarray]:
        """The frame :meth:`submit` started: rgb uint8 (H, W, 3) and depth uint16 mm (H, W)."""
        conn = self._conns[robot]
        self.waiting.discard(robot)
        h, w = self._shape[robot]
        try:
            rgb = np.frombuffer(conn.recv_bytes(), np.uint8).reshape(h, w, 3)
            depth = np.frombuffer(conn.recv_bytes(), np.uint16).reshape(h, w)
        except EOFError:
            raise RuntimeError(f"the render process of {robot}'s camera died") from None
        return rgb, depth

    @staticmethod
    def _recv(conn):
        try:
            return conn.recv()
        except EOFError:
            raise RuntimeError("a render process died") from None

    def close(self) -> None:
        for conn in self._conns.values():
            try:
                conn.send(("close",))
            except (BrokenPipeError, OSError):
                pass
            conn.close()
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()
                proc.join()
        self._procs.clear()
