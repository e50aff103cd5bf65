"""The dashboard live: its Zenoh side against an in-process router, and the page in a real
headless Chromium (Debian's `chromium`, driven by playwright) with no system, then with the
whole system of `handover up` running."""

from __future__ import annotations

import contextlib
import io
import os
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from _support import ROOT, free_port
from test_dashboard import HOSTILE, sample_tree

from dashboard.server import Bus, Dashboard, DashboardConfig
from handover.router import free_loopback_endpoint, open_router
from protocol import codec
from protocol import messages as m
from protocol.keys import ROBOTS
from protocol.session import ZenohSettings, open_session, wait_matching

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader"]


def wait_until(predicate, timeout_s: float, what: str, step_s: float = 0.05) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(step_s)


def test_the_bus_feeds_the_page_over_zenoh():
    endpoint = free_loopback_endpoint()
    settings = ZenohSettings(connect=(endpoint,))
    config = DashboardConfig(port=free_port())
    with open_router([endpoint]):
        bus = Bus(settings, config)
        dash = Dashboard(config, bus)
        stop = threading.Event()
        thread = threading.Thread(target=bus.run, args=(stop,), daemon=True)
        thread.start()
        try:
            k = bus.keys
            with open_session(ZenohSettings(connect=(endpoint,), connect_timeout_s=10)) as s:
                wait_until(lambda: bus.connected, 10, "the bus to connect")
                clock = s.declare_publisher(k.clock)
                agent = s.declare_publisher(k.agent_state("youbot2"))
                camera = s.declare_publisher(k.camera_rgb("youbot2"))
                assert wait_matching([clock, agent, camera], 10)
                token = s.liveliness().declare_token(k.alive("youbot2", "arm"))
                codec.put_json(clock, None, m.Clock(stamp=3.0, tick=90, dt_s=1 / 30, episode=4))
                codec.put_json(agent, None, m.AgentState(stamp=3.0, robot="youbot2",
                                                         phase="wait_view", phase_since=2.0))
                rgb = np.full((24, 32, 3), 200, np.uint8)
                header = m.ImageHeader(stamp=3.0, seq=1, tick=90, width=32, height=24,
                                       encoding="rgb8", frame="youbot2/camera_optical")
                codec.put_image(s, k.camera_rgb("youbot2"), header, rgb, block=True)

                def fed() -> bool:
                    dash.drain()
                    st = dash.state
                    return (st.episode == 4 and st.robots["youbot2"].phase == "wait_view"
                            and st.alive.get("youbot2/arm") is True and "youbot2" in bus.images)

                try:
                    wait_until(fed, 10, "the clock, the phase, the token and the image")
                except AssertionError:
                    st = dash.state
                    raise AssertionError(f"episode {st.episode}, phase "
                                         f"{st.robots['youbot2'].phase}, alive {st.alive}, "
                                         f"images {list(bus.images)}") from None
                dash.render(now=time.monotonic())
                assert dash.images["youbot2"].image.shape == (24, 32, 3)
                assert "Live" in dash.md_banner.content
                token.undeclare()  # a process that goes away is shown at once

                def arm_alive_is(alive: bool, what: str) -> None:
                    def seen() -> bool:
                        dash.drain()
                        return dash.state.alive.get("youbot2/arm") is alive

                    wait_until(seen, 5, what)
                    dash.render(now=time.monotonic())

                arm_alive_is(False, "the token's end")
                assert "| youbot2/arm | 🔴 **gone** | 0 |" in dash.md_health.content
                token = s.liveliness().declare_token(k.alive("youbot2", "arm"))  # restarted
                arm_alive_is(True, "the token's return")
                assert "| youbot2/arm | 🟢 alive | **1** |" in dash.md_health.content
                token.undeclare()
        finally:
            stop.set()
            thread.join(10)
            dash.close()
    assert not thread.is_alive()


# -- in a browser -------------------------------------------------------------------------------
@contextlib.contextmanager
def browser_page(url: str):
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"no Chromium at {CHROMIUM} (scripts/setup.sh installs Debian's `chromium`)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url, wait_until="domcontentloaded")
            yield page
            assert not errors, errors
        finally:
            browser.close()


def page_text(page) -> str:
    return page.evaluate("() => document.body.innerText")


def wait_text(page, pattern: str, timeout_s: float) -> re.Match:
    """Wait until the page's visible text matches ``pattern``; return the match."""
    deadline = time.monotonic() + timeout_s
    while True:
        found = re.search(pattern, page_text(page))
        if found:
            return found
        if time.monotonic() > deadline:
            raise AssertionError(f"no {pattern!r} on the page after {timeout_s} s:\n"
                                 f"{page_text(page)[:3000]}")
        page.wait_for_timeout(250)


def running_path(page, robot: str) -> list[tuple[int, str]]:
    """(data-id, data-status) of every line of ``robot``'s tree highlighted as the running
    path, top to bottom."""
    return [tuple(x) for x in page.eval_on_selector_all(
        f'.bt-tree[data-robot="{robot}"] .bt-node.running-path',
        "els => els.map(e => [Number(e.dataset.id), e.dataset.status])")]


def test_the_page_shows_both_trees_fed_over_zenoh_with_their_running_paths():
    endpoint = free_loopback_endpoint()
    config = DashboardConfig(port=free_port())
    with open_router([endpoint]):
        bus = Bus(ZenohSettings(connect=(endpoint,)), config)
        dash = Dashboard(config, bus)
        halt = threading.Event()
        threads = [threading.Thread(target=bus.run, args=(halt,), daemon=True),
                   threading.Thread(target=dash.run, args=(halt,), daemon=True)]
        for t in threads:
            t.start()
        try:
            k = bus.keys
            with open_session(ZenohSettings(connect=(endpoint,), connect_timeout_s=10)) as s, \
                    browser_page(dash.url) as page:
                wait_until(lambda: bus.connected, 10, "the bus to connect")
                pubs = {r: s.declare_publisher(k.agent_tree(r)) for r in ROBOTS}
                assert wait_matching(list(pubs.values()), 10)
                wait_text(page, r"youbot1: no behaviour tree yet", 30)
                for r in ROBOTS:
                    codec.put_json(pubs[r], None, sample_tree(r))
                for r in ROBOTS:
                    wait_until(lambda r=r: running_path(page, r), 10, f"{r}'s tree on the page",
                               step_s=0.25)
                    assert running_path(page, r) == [
                        (0, "running"), (4, "running"), (7, "running"), (9, "running")]
                    tree = f'.bt-tree[data-robot="{r}"]'
                    assert page.locator(f"{tree} .bt-node").count() == 10  # 4 folded away
                    line = page.locator(f"{tree} .running-path").first
                    assert line.is_visible()
                    look = line.evaluate("e => [getComputedStyle(e).fontWeight, "
                                         "getComputedStyle(e).backgroundColor]")
                    assert look == ["700", "rgb(232, 240, 254)"], look
                    # The failed condition is marked; its hostile name is text, not markup.
                    failed = page.locator(f'{tree} .bt-node.failed[data-status="failure"]')
                    assert failed.count() == 1 and HOSTILE in failed.inner_text()
                    assert page.locator(f"{tree} script, {tree} [onmouseover]").count() == 0
                assert "running: task → phases → approach → search" in page_text(page)
                # A new tree replaces the old one: youbot1's task is done, nothing runs.
                done = sample_tree("youbot1", stamp=13.0)
                codec.put_json(pubs["youbot1"], None, done.model_copy(update={"nodes": [
                    n.model_copy(update={"status": "success"}) for n in done.nodes]}))
                wait_until(lambda: not running_path(page, "youbot1"), 10,
                           "youbot1's new tree", step_s=0.25)
                assert page.locator('.bt-tree[data-robot="youbot1"] .bt-node').count() == 1
                assert len(running_path(page, "youbot2")) == 4
        finally:
            halt.set()
            for t in threads:
                t.join(10)
            dash.close()
    assert not any(t.is_alive() for t in threads)


def start(argv: list[str]) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "handover", *argv], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def stop(proc: subprocess.Popen) -> str:
    proc.send_signal(2)  # Ctrl-C
    try:
        out, _ = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        raise AssertionError(f"{proc.args} ignored Ctrl-C:\n{out[-3000:]}") from None
    return out


def wait_http(port: int, proc: subprocess.Popen, timeout_s: float = 60.0) -> None:
    import urllib.request

    def up() -> bool:
        if proc.poll() is not None:
            raise AssertionError(f"{proc.args} exited:\n{proc.stdout.read()[-3000:]}")
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=1) as r:
                return r.status == 200
        except OSError:
            return False

    wait_until(up, timeout_s, f"the page on port {port}", step_s=0.2)


def test_a_dashboard_with_no_system_says_so_and_keeps_waiting():
    port, endpoint = free_port(), free_loopback_endpoint()
    proc = start(["dashboard", "--port", str(port), "--connect", endpoint])
    try:
        wait_http(port, proc)
        with browser_page(f"http://127.0.0.1:{port}/") as page:
            tries = int(wait_text(page, r"No system running.*\((\d+) tries", 30).group(1))
            # Started without --allow-control: no controls on the page.
            assert "Controls" not in page_text(page)
            assert page.get_by_role("button", name="Reset episode").count() == 0
            # It keeps trying ...
            later = wait_text(page, r"No system running.*\((\d+) tries", 10)
            wait_until(lambda: int(wait_text(page, r"\((\d+) tries", 5).group(1)) > tries, 15,
                       "more connection attempts")
            assert later
            # ... and connects once a router comes: the page then waits for a simulation.
            with open_router([endpoint]):
                wait_text(page, r"connected to .*but no simulation publishes", 30)
    finally:
        out = stop(proc)
    assert proc.returncode == 0, out[-3000:]


def canvas_renders(page) -> bool:
    """The 3D view (three.js canvas) shows more than a flat background."""
    from PIL import Image

    box = page.locator("canvas[data-engine]").first.bounding_box()
    if not box or box["width"] < 100:
        return False
    shot = page.screenshot(clip={"x": box["x"] + box["width"] * 0.5, "y": box["y"] + 100,
                                 "width": box["width"] * 0.45, "height": box["height"] - 200})
    arr = np.asarray(Image.open(io.BytesIO(shot)).convert("RGB"))
    return len(np.unique(arr.reshape(-1, 3) // 8, axis=0)) > 20


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_the_page_follows_the_running_task_and_resets_it():
    port, endpoint = free_port(), free_loopback_endpoint()
    # Lockstep, so the episode is the sweep's: seed 4 of the honest world, in which youBot_1
    # says "view" at about 92 s of sim time (README, "The whole task", revision 2399ba4; not
    # every layout gets there yet).
    proc = start(["up", "--listen", endpoint, "--dashboard-port", str(port), "--seed", "4",
                  "--sim-mode", "lockstep"])
    try:
        wait_http(port, proc, timeout_s=120)
        with browser_page(f"http://127.0.0.1:{port}/") as page:
            wait_text(page, r"Live: connected", 60)
            wait_until(lambda: canvas_renders(page), 60, "the 3D view to render", step_s=0.5)
            first = wait_text(page, r"youbot1: (\w+) since", 60).group(1)
            wait_text(page, r"youbot2: (\w+) since", 60)
            # Both robots' behaviour trees, each with its running path from the root down.
            for r in ROBOTS:
                wait_until(lambda r=r: running_path(page, r)[:1] == [(0, "running")], 60,
                           f"{r}'s behaviour tree with its running path", step_s=0.5)
                path = running_path(page, r)
                assert all(status == "running" for _, status in path), (r, path)
                assert page.locator(f'.bt-tree[data-robot="{r}"] .bt-node[data-depth="0"]'
                                    ).first.get_attribute("class").split() == [
                                        "bt-node", "running-path"]
            # The phases change as the task runs; the first word appears in the timeline.
            wait_until(lambda: wait_text(page, r"youbot1: (\w+) since", 5).group(1) != first,
                       120, "youBot_1's next phase", step_s=0.5)
            wait_text(page, r"view\s+youbot1 → youbot2\s+[\d.]+", 600)
            episode = int(wait_text(page, r"Episode (\d+)", 5).group(1))
            seed_box = page.get_by_label("seed")
            seed_box.fill("11")
            seed_box.press("Tab")
            page.get_by_role("button", name="Reset episode").click()
            wait_text(page, rf"Episode {episode + 1} · seed 11", 60)
            wait_text(page, r"No word said yet", 30)  # the new episode's timeline is empty
    finally:
        out = stop(proc)
    assert "dashboard: http://127.0.0.1:" in out, out[-3000:]
    assert re.search(r"progress \| youbot1 \w+ · youbot2 \w+ · sim [\d.]+ s · RTF", out), \
        out[-3000:]
