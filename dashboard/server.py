"""``handover dashboard``: the viser web page of the running system.

Three threads:

- **bus** (:class:`Bus`): opens the Zenoh session (retrying for as long as no router answers),
  subscribes to what the page shows and keeps the samples: JSON messages in a bounded inbox,
  camera images as the latest frame per robot only. Its callbacks only store bytes: the
  dashboard never holds a publisher up.
- **page** (:meth:`Dashboard.run`, the main thread): ``ui_hz`` times a second it decodes the
  inbox into the :class:`~dashboard.state.DashboardState` and, while a browser is connected,
  updates the page: the 3D scene,
  the panels' text, the plots (``plot_hz``), the behaviour trees (``tree_hz``) and the camera
  images (``image_hz``, JPEG). viser
  coalesces an update with the next one of the same element while the browser is behind, so
  a slow browser sees fewer frames, never a backlog.
- viser's own web server.

The page only subscribes. With ``--allow-control`` it also shows reset (with a seed), pause and
resume, published on ``<root>/sim/control``. It binds to 127.0.0.1 unless ``--host`` says
otherwise.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import logging
import os
import threading
import time
from dataclasses import dataclass

import numpy as np
import viser
import zenoh
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from handover.processes import PROCESS_TABLE
from protocol import codec
from protocol import messages as m
from protocol.keys import ROBOTS, Keys
from protocol.session import (
    RouterUnreachable,
    ZenohSettings,
    add_zenoh_args,
    declare_alive,
    open_session,
    settings_from_args,
    stop_on_signals,
)

from . import text
from .overlay import draw_overlay
from .scene import ROBOT_COLORS, SceneView
from .state import DashboardState
from .tree import tree_html

log = logging.getLogger("dashboard")

HOST_ENV = "HANDOVER_DASHBOARD_HOST"
"""Environment variable for ``--host`` (compose binds the page to 0.0.0.0 in its container)."""
ROLE = "dashboard"
"""The dashboard's liveliness key is ``<root>/alive/dashboard/dashboard``."""


class DashboardConfig(BaseModel):
    """The dashboard process's one config."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    host: str = "127.0.0.1"
    port: int = Field(8080, ge=1, le=65535)
    allow_control: bool = False
    ui_hz: float = Field(10.0, gt=0.0, le=60.0)
    """Page updates per second: scene, text."""
    plot_hz: float = Field(2.0, gt=0.0, le=30.0)
    tree_hz: float = Field(4.0, gt=0.0, le=30.0)
    """Behaviour-tree redraws per second at most (a tree may change every tick)."""
    image_hz: float = Field(5.0, gt=0.0, le=30.0)
    """Camera images sent per second, per robot."""
    jpeg_quality: int = Field(80, ge=10, le=100)
    plot_points: int = Field(1500, ge=10)
    """Most points per plot series sent to the browser."""
    stale_after_s: float = Field(3.0, gt=0.0)
    """Wall seconds without a sim message after which the page says the sim is silent."""
    inbox_max: int = Field(20_000, ge=100)
    """JSON samples kept for the page thread; the oldest go first when it falls behind."""


@dataclass(frozen=True)
class _Raw:
    key: str
    payload: bytes
    encoding: str


class Bus:
    """The dashboard's Zenoh side (see the module docstring)."""

    def __init__(self, settings: ZenohSettings, config: DashboardConfig) -> None:
        self.settings = settings
        self.keys = settings.keys
        self.inbox: collections.deque[_Raw] = collections.deque(maxlen=config.inbox_max)
        self.liveliness: collections.deque[tuple[str, bool]] = collections.deque()
        self.images: dict[str, tuple[bytes, bytes]] = {}
        """Latest (payload, attachment) of each robot's RGB camera."""
        self.session: zenoh.Session | None = None
        self.attempts = 0
        self.dropped = 0
        """Samples dropped because the page thread fell ``inbox_max`` behind."""
        self.last_sim_wall: float | None = None
        self._lock = threading.Lock()
        k = self.keys
        self._rgb = {k.camera_rgb(r): r for r in ROBOTS}
        self._sim_keys = {k.clock, k.status}

    @property
    def connected(self) -> bool:
        return self.session is not None

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        robot = self._rgb.get(key)
        if robot is not None:
            att = sample.attachment
            with self._lock:
                self.images[robot] = (sample.payload.to_bytes(),
                                      att.to_bytes() if att is not None else b"")
            return
        if key in self._sim_keys:
            self.last_sim_wall = time.monotonic()
        if len(self.inbox) == self.inbox.maxlen:
            self.dropped += 1  # the page thread is behind: the oldest sample goes
        self.inbox.append(_Raw(key, sample.payload.to_bytes(), str(sample.encoding)))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        self.liveliness.append((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def take_images(self) -> dict[str, tuple[bytes, bytes]]:
        with self._lock:
            out, self.images = self.images, {}
        return out

    def subscriptions(self) -> list[str]:
        """Every key expression the page needs (laser, odometry, commands and acks left out)."""
        k = self.keys
        keys = [k.clock, k.status, k.truth_world, k.link("*", "*")]
        for r in ROBOTS:
            keys += [k.camera_rgb(r), k.perception_object(r), k.perception_markers(r),
                     k.servo_error(r), k.agent_state(r), k.agent_tree(r)]
        return keys

    def run(self, stop: threading.Event) -> None:
        """Connect (retrying while no router answers), subscribe, and wait for ``stop``."""
        quick = dataclasses.replace(self.settings, connect_timeout_s=0.0)
        while not stop.is_set():
            self.attempts += 1
            try:
                session = open_session(quick)
            except RouterUnreachable:
                if self.attempts == 1:
                    log.info("no Zenoh router at %s yet: waiting", ", ".join(quick.connect))
                stop.wait(1.0)
                continue
            with session:
                subs = [session.declare_subscriber(key, self._on_sample)
                        for key in self.subscriptions()]
                alive = session.liveliness().declare_subscriber(
                    self.keys.alive_all, self._on_alive, history=True)
                token = declare_alive(session, self.keys, ROLE, ROLE)
                self.session = session
                log.info("connected to %s", ", ".join(quick.connect))
                stop.wait()
                self.session = None
                token.undeclare()
                alive.undeclare()
                for s in subs:
                    s.undeclare()

    def control(self, msg: m.SimControl) -> bool:
        """Publish a control message; False when not connected."""
        session = self.session
        if session is None:
            return False
        codec.put_json(session, self.keys.control, msg)
        return True


def expected_processes(keys: Keys) -> list[str]:
    """The liveliness names ("robot/service") of the router and every process of the table."""
    names = ["router/router"]
    for spec in PROCESS_TABLE:
        if spec.robot and spec.service:
            names.append(f"{spec.robot}/{spec.service}")
    return names


class Dashboard:
    """The page: a :class:`DashboardState` fed from the :class:`Bus`, drawn with viser."""

    def __init__(self, config: DashboardConfig, bus: Bus) -> None:
        self.config = config
        self.bus = bus
        self.keys = bus.keys
        self.state = DashboardState()
        self.invalid: collections.Counter[str] = collections.Counter()
        self._dispatch = self._build_dispatch()
        self._alive_prefix = self.keys.alive_all[:-2]
        self.server = viser.ViserServer(host=config.host, port=config.port, verbose=False)
        if self.server.get_port() != config.port:  # viser moves on to a free port: refuse
            self.server.stop()
            raise OSError(f"port {config.port} is in use")
        self.server.gui.configure_theme(control_width="large", dark_mode=False)
        self.scene = SceneView(self.server)
        self._build_panel()
        self._last_plot = 0.0
        self._last_image = 0.0
        self._last_tree = 0.0
        self._drawn_trees: dict[str, m.AgentTree | None] = {r: None for r in ROBOTS}
        """The tree each robot's block last showed (None: "no tree yet")."""
        self._drawn_truth: m.TruthWorld | None = None
        self._drawn_plots: dict[tuple[str, str], tuple] = {}
        """What each plot last showed: (samples, last sample time, phases) - unchanged plots
        are not sent again."""

    # -- decoding -------------------------------------------------------------------------
    def _build_dispatch(self) -> dict[str, tuple[type[BaseModel], object]]:
        k, s = self.keys, self.state
        d: dict[str, tuple[type[BaseModel], object]] = {
            k.clock: (m.Clock, s.on_clock),
            k.status: (m.SimStatus, s.on_status),
            k.truth_world: (m.TruthWorld, s.on_truth),
        }
        for r in ROBOTS:
            d[k.perception_object(r)] = (m.PerceptionObject, lambda msg, r=r: s.on_object(r, msg))
            d[k.perception_markers(r)] = (m.PerceptionMarkers,
                                          lambda msg, r=r: s.on_markers(r, msg))
            d[k.servo_error(r)] = (m.ServoError, lambda msg, r=r: s.on_error(r, msg))
            d[k.agent_state(r)] = (m.AgentState, s.on_agent)
            d[k.agent_tree(r)] = (m.AgentTree, s.on_tree)
            for q in ROBOTS:
                if q != r:
                    d[k.link(r, q)] = (m.LinkWord,
                                       lambda msg, r=r, q=q: s.on_link(r, q, msg))
        return d

    def feed(self, key: str, payload: bytes, encoding: str) -> bool:
        """Decode one JSON sample into the state; False (counted, logged) when invalid."""
        entry = self._dispatch.get(key)
        if entry is None:
            return False
        model, handler = entry
        try:
            msg = codec.decode_json(model, payload, encoding)
        except codec.DecodeError as exc:
            self.invalid[key] += 1
            if self.invalid[key] == 1:
                log.warning("invalid message on %s: %s", key, exc.reason)
            return False
        handler(msg)
        return True

    def drain(self) -> None:
        bus = self.bus
        while bus.liveliness:
            key, alive = bus.liveliness.popleft()
            self.state.on_liveliness(key[len(self._alive_prefix):], alive)
        while bus.inbox:
            raw = bus.inbox.popleft()
            self.feed(raw.key, raw.payload, raw.encoding)

    # -- the page -------------------------------------------------------------------------
    def _build_panel(self) -> None:
        gui = self.server.gui
        gui.add_markdown("## Cooperative youBots: the handover")
        self.md_banner = gui.add_markdown("Starting …")
        self.md_summary = gui.add_markdown("")
        self.md_robot = {r: gui.add_markdown(f"**{r}**: no phase yet") for r in ROBOTS}
        with gui.add_folder("Protocol"):
            self.md_timeline = gui.add_markdown("")
        with gui.add_folder("Behaviour trees"):
            self.html_tree = {r: gui.add_html(tree_html(None, r)) for r in ROBOTS}
        with gui.add_folder("Cameras"):
            blank = np.zeros((240, 320, 3), np.uint8)
            self.images = {r: gui.add_image(blank, label=f"{r} camera", format="jpeg",
                                            jpeg_quality=self.config.jpeg_quality)
                           for r in ROBOTS}
        self.plots: dict[tuple[str, str], viser.GuiUplotHandle] = {}
        self.md_legend: dict[str, viser.GuiMarkdownHandle] = {}
        for r in ROBOTS:
            with gui.add_folder(f"Errors {r}", expand_by_default=False):
                self.md_legend[r] = gui.add_markdown("")
                for ch, (name, unit, title) in text.CHANNELS.items():
                    color = "#{:02x}{:02x}{:02x}".format(*ROBOT_COLORS[r])
                    self.plots[(r, ch)] = gui.add_uplot(
                        (np.zeros(2), np.zeros(2), np.zeros(2)),
                        ({"label": "sim time (s)"},
                         {"label": f"{name} ({unit})", "stroke": color, "width": 0,
                          "scale": "y", "points": {"show": True, "size": 3, "fill": color}},
                         {"label": "phase #", "stroke": "#999999", "width": 0,
                          "scale": "phase", "points": {"show": True, "size": 2,
                                                       "fill": "#999999"}}),
                        title=f"{r}: {title}", aspect=2.0, visible=False,
                        scales={"x": {"time": False}, "y": {"auto": True},
                                "phase": {"auto": True}},
                        axes=({"label": "s"}, {"scale": "y", "label": unit},
                              {"scale": "phase", "side": 1, "grid": {"show": False}}))
        with gui.add_folder("Health"):
            self.md_health = gui.add_markdown("")
        if self.config.allow_control:
            with gui.add_folder("Controls"):
                self.seed = gui.add_number("seed", initial_value=0, min=0, max=2**31 - 1, step=1)
                reset = gui.add_button("Reset episode")
                pause = gui.add_button("Pause")
                resume = gui.add_button("Resume")
                self.md_control = gui.add_markdown("")
            reset.on_click(lambda _: self._control(
                m.SimControl(command="reset", seed=int(self.seed.value))))
            pause.on_click(lambda _: self._control(m.SimControl(command="pause")))
            resume.on_click(lambda _: self._control(m.SimControl(command="resume")))

    def _control(self, msg: m.SimControl) -> None:
        what = msg.command + (f" (seed {msg.seed})" if msg.seed is not None else "")
        sent = self.bus.control(msg)
        self.md_control.content = f"sent {what}" if sent else f"not sent ({what}): no router"
        log.info("control %s: %s", what, "sent" if sent else "not connected")

    def connection(self) -> text.Connection:
        b = self.bus
        silent = None if b.last_sim_wall is None else time.monotonic() - b.last_sim_wall
        return text.Connection(router=", ".join(b.settings.connect) or "(scouting)",
                               connected=b.connected, attempts=b.attempts,
                               sim_silent_s=silent, stale_after_s=self.config.stale_after_s)

    def render(self, now: float) -> None:
        """Update the page from the state (``now``: monotonic wall time)."""
        s = self.state
        self.md_banner.content = text.banner(self.connection())
        self.md_summary.content = text.summary(s)
        for r in ROBOTS:
            self.md_robot[r].content = text.robot_phases(s, r)
        self.md_timeline.content = text.timeline(s)
        extra = f"  \ninvalid messages refused: {sum(self.invalid.values())}" \
            if self.invalid else ""
        if self.bus.dropped:
            extra += f"  \nmessages dropped (the page fell behind): {self.bus.dropped}"
        self.md_health.content = text.health(s, expected_processes(self.keys)) + extra
        if s.status is not None and s.status.world is not None:
            self.scene.set_world(s.status.world)  # (nothing to do while it is the same)
        if s.truth is not None and s.truth is not self._drawn_truth:
            self._drawn_truth = s.truth
            self.scene.update(s.truth, {r: v.path_m for r, v in s.robots.items()})
        if now - self._last_plot >= 1.0 / self.config.plot_hz:
            self._last_plot = now
            self._render_plots()
        if now - self._last_image >= 1.0 / self.config.image_hz:
            self._last_image = now
            self._render_images()
        if now - self._last_tree >= 1.0 / self.config.tree_hz:
            self._last_tree = now
            self._render_trees()

    def _render_plots(self) -> None:
        for (r, ch), handle in self.plots.items():
            view = self.state.robots[r]
            mark = (len(view.t_s), view.t_s[-1] if view.t_s else None, len(view.phases))
            if self._drawn_plots.get((r, ch)) == mark:
                continue
            self._drawn_plots[(r, ch)] = mark
            t, v, phase = text.plot_data(self.state, r, ch, self.config.plot_points)
            if len(t) < 2:
                handle.visible = False
                continue
            handle.data = (t, v, phase)
            handle.visible = True
        for r in ROBOTS:
            self.md_legend[r].content = "phase #: " + text.phase_legend(self.state, r)

    def _render_trees(self) -> None:
        for r in ROBOTS:
            tree = self.state.robots[r].tree
            if tree is not self._drawn_trees[r]:  # a new tree, or none (a new episode)
                self._drawn_trees[r] = tree
                self.html_tree[r].content = tree_html(tree, r)

    def _render_images(self) -> None:
        for r, (payload, attachment) in self.bus.take_images().items():
            try:
                img = codec.decode_image(payload, attachment or None)
            except codec.DecodeError as exc:
                self.invalid[self.keys.camera_rgb(r)] += 1
                log.warning("invalid image from %s: %s", r, exc.reason)
                continue
            if img.header.encoding != "rgb8":
                continue
            view = self.state.robots[r]
            self.images[r].image = draw_overlay(img.pixels, img.header.stamp, view.obj,
                                                view.markers, view.error)

    def run(self, stop: threading.Event) -> None:
        period = 1.0 / self.config.ui_hz
        while not stop.is_set():
            t0 = time.monotonic()
            self.drain()
            if self.server.get_clients():  # nobody watching: keep the state, draw nothing
                self.render(t0)
            stop.wait(max(0.0, period - (time.monotonic() - t0)))

    def close(self) -> None:
        self.server.stop()
        self.scene.close()

    @property
    def url(self) -> str:
        return f"http://{self.config.host}:{self.server.get_port()}"


# -- command line ---------------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    d = DashboardConfig()
    g = p.add_argument_group("dashboard")
    g.add_argument("--host", default=os.environ.get(HOST_ENV, d.host),
                   help=f"address the web page binds to [{HOST_ENV}] (default %(default)s: "
                        "this machine only)")
    g.add_argument("--port", type=int, default=d.port, help="web page port (default %(default)s)")
    g.add_argument("--allow-control", action="store_true",
                   help="show reset/pause/resume, sent on <root>/sim/control (default off)")
    g.add_argument("--image-hz", type=float, default=d.image_hz,
                   help="camera images per second and robot (default %(default)s)")
    g.add_argument("--plot-hz", type=float, default=d.plot_hz,
                   help="plot updates per second (default %(default)s)")
    add_zenoh_args(p)


def config_from_args(args: argparse.Namespace) -> DashboardConfig:
    try:
        return DashboardConfig(host=args.host, port=args.port, allow_control=args.allow_control,
                               image_hz=args.image_hz, plot_hz=args.plot_hz)
    except ValidationError as exc:
        first = exc.errors()[0]
        flag = "--" + "-".join(map(str, first["loc"])).replace("_", "-")
        raise SystemExit(f"handover dashboard: {flag}: {first['msg']}") from None


def run(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    settings = settings_from_args(args)
    stop = stop_on_signals()
    bus = Bus(settings, config)
    try:
        dash = Dashboard(config, bus)
    except OSError as exc:
        raise SystemExit(f"handover dashboard: cannot serve on {config.host}:{config.port}: "
                         f"{exc}") from None
    print(f"dashboard: {dash.url}", flush=True)
    bus_thread = threading.Thread(target=bus.run, args=(stop,), name="dashboard-bus",
                                  daemon=True)
    bus_thread.start()
    try:
        dash.run(stop)
    finally:
        stop.set()
        bus_thread.join(timeout=5.0)
        dash.close()
    return 0


__all__ = ["Bus", "Dashboard", "DashboardConfig", "expected_processes", "run", "add_arguments"]
