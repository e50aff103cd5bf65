"""Access control on the embedded router: who may connect, publish and subscribe to what."""

from __future__ import annotations

import time

import pytest
import zenoh
from _support import ROOT

from handover.access import DEMO_CREDENTIALS, IDENTITIES, users_text
from handover.compose import deploy_files
from handover.router import free_loopback_endpoint, open_router
from protocol.keys import Keys
from protocol.session import RouterUnreachable, ZenohSettings, open_session

K = Keys()


def settings(endpoint: str, user: str | None, password: str | None = None) -> ZenohSettings:
    pw = DEMO_CREDENTIALS.get(user or "") if password is None else password
    return ZenohSettings(connect=(endpoint,), connect_timeout_s=0.5 if password else 5.0,
                         user=user, password=pw)


@pytest.fixture(scope="module")
def router(tmp_path_factory):
    users = tmp_path_factory.mktemp("acl") / "users.txt"
    users.write_text(users_text())
    endpoint = free_loopback_endpoint()
    with open_router([endpoint], users_file=str(users)):
        yield endpoint


def test_the_committed_router_config_and_users_match_the_code():
    for rel, text in deploy_files().items():
        assert (ROOT / rel).read_text() == text, f"{rel} is stale: run `handover compose --write .`"
    assert set(DEMO_CREDENTIALS) == set(IDENTITIES)


def test_a_session_without_valid_credentials_is_refused(router):
    for user, password in [(None, None), ("youbot1", "wrong"), ("nobody", "x")]:
        with pytest.raises(RouterUnreachable, match="refuses a session"):
            open_session(ZenohSettings(connect=(router,), connect_timeout_s=0.5, user=user,
                                       password=password))


def deliveries(endpoint: str, writes: list[tuple[str, str]], listen_as: str = "observer",
               listen_on: str = "coop/**") -> set[tuple[str, str]]:
    """Each (identity, key) of ``writes`` put once; which arrived at a subscriber of
    ``listen_as`` on ``listen_on``."""
    got: list[tuple[str, str]] = []
    sessions = {who: open_session(settings(endpoint, who)) for who, _ in writes}
    try:
        with open_session(settings(endpoint, listen_as)) as listener:
            listener.declare_subscriber(listen_on, lambda s: got.append(
                (s.payload.to_bytes().decode(), str(s.key_expr))))
            time.sleep(0.5)  # the subscription reaches the router
            for who, key in writes:
                sessions[who].put(key, who.encode())  # the payload says who wrote it
            time.sleep(0.5)
    finally:
        for s in sessions.values():
            s.close()
    return {w for w in writes if w in got}


def test_each_robot_publishes_only_its_own_keys_and_words(router):
    allowed = [("youbot1", K.base_cmd("youbot1")), ("youbot1", K.arm_goal("youbot1")),
               ("youbot1", K.link("youbot1", "youbot2")), ("youbot1", K.ack("youbot1", "servo")),
               ("youbot2", K.gripper_cmd("youbot2")), ("youbot2", K.agent_state("youbot2")),
               ("sim", K.camera_info("youbot1")), ("sim", K.truth_world),
               ("observer", K.control), ("dashboard", K.control)]
    denied = [("youbot2", K.base_cmd("youbot1")),  # the other robot's commands
              ("youbot1", K.link("youbot2", "youbot1")),  # a word in the partner's name
              ("youbot1", K.ack("youbot2", "arm")), ("youbot1", K.control),
              ("youbot1", K.camera_info("youbot1")),  # sensors: the sim's only
              ("youbot2", K.joints_state("youbot2")), ("youbot1", K.clock),
              ("youbot2", K.truth_world), ("observer", K.base_cmd("youbot1")),
              ("dashboard", K.link("youbot1", "youbot2")), ("observer", K.status)]
    got = deliveries(router, allowed + denied)
    assert got == set(allowed), (f"denied but should pass: {set(allowed) - got}; "
                                 f"passed but should be denied: {got - set(allowed)}")


@pytest.mark.parametrize("who, sees", [("youbot1", False), ("youbot2", False),
                                       ("dashboard", True), ("observer", True)])
def test_services_may_not_subscribe_to_ground_truth(router, who, sees):
    got = deliveries(router, [("sim", K.truth_world)], listen_as=who,
                     listen_on=K.truth_all)
    assert bool(got) == sees
    # The same robot still gets its own sensors.
    if not sees:
        assert deliveries(router, [("sim", K.joints_state(who))], listen_as=who,
                          listen_on=K.joints_state(who))


def test_puts_on_wildcards_reach_no_one(router):
    """A put on a wildcard key expression is inside no identity's allow-list: refused, even
    where it would match keys the writer may publish (the deny rules of before let these
    through to youbot2's subscribers)."""
    writes = [(who, key) for who in ("observer", "youbot1", "dashboard")
              for key in ("coop/*/base/cmd", "coop/**", "coop/link/*/youbot2",
                          "coop/youbot2/**", "coop/link/youbot1/*")]
    assert deliveries(router, writes, listen_as="youbot2") == set()
    assert deliveries(router, writes, listen_as="observer") == set()


@pytest.mark.parametrize("listen_on", ["coop/**", "coop/sim/**", "**", K.truth_all])
def test_no_robot_receives_ground_truth_whatever_it_subscribes_to(router, listen_on):
    for robot in ("youbot1", "youbot2"):
        got = deliveries(router, [("sim", K.truth_world), ("sim", K.joints_state(robot)),
                                  ("sim", K.clock)], listen_as=robot, listen_on=listen_on)
        assert ("sim", K.truth_world) not in got, (robot, listen_on)
        if listen_on == "coop/**":
            assert ("sim", K.joints_state(robot)) in got  # its own sensors still come


def test_robots_receive_only_what_they_consume(router):
    """Each robot's sessions get the clock, their own robot's keys and the words and acks
    addressed to them, not the other robot's sensors or commands."""
    writes = [("sim", K.camera_info("youbot2")), ("sim", K.joints_state("youbot1")),
              ("youbot2", K.base_cmd("youbot2")), ("youbot2", K.link("youbot2", "youbot1")),
              ("youbot1", K.ack("youbot1", "servo")), ("sim", K.status)]
    got = deliveries(router, writes, listen_as="youbot1")
    assert got == {("sim", K.joints_state("youbot1")), ("youbot2", K.link("youbot2", "youbot1")),
                   ("youbot1", K.ack("youbot1", "servo"))}


def _answers(endpoint: str, answerer: str, key: str, asker: str) -> list[bytes]:
    """Replies that ``asker`` gets to a query on ``key`` answered by ``answerer``."""
    import threading

    stop = threading.Event()
    with open_session(settings(endpoint, answerer)) as a, \
            open_session(settings(endpoint, asker)) as q:
        queryable = a.declare_queryable(key)

        def serve():
            while not stop.is_set():
                query = queryable.try_recv()
                if query is None:
                    time.sleep(0.01)
                    continue
                query.reply(key, answerer.encode())

        t = threading.Thread(target=serve)
        t.start()
        time.sleep(0.5)
        try:
            return [r.ok.payload.to_bytes() for r in q.get(key, timeout=1.5) if r.ok is not None]
        finally:
            stop.set()
            t.join()


def test_only_a_robot_answers_for_its_own_link_log(router):
    link = K.link("youbot1", "youbot2")
    assert _answers(router, "youbot1", link, "youbot2") == [b"youbot1"]  # a restarted partner
    assert _answers(router, "observer", link, "youbot2") == []  # a forged log reaches no one
    assert _answers(router, "youbot1", link, "observer") == []  # nor do tools ask it


def test_liveliness_tokens_only_under_ones_own_identity(router):
    def tokens(who: str, key: str) -> set[str]:
        with open_session(settings(router, who)) as s, \
                open_session(settings(router, "dashboard")) as watcher:
            token = s.liveliness().declare_token(key)  # kept: a dropped token is undeclared
            time.sleep(0.5)
            seen = {str(r.ok.key_expr) for r in watcher.liveliness().get("coop/alive/**",
                                                                          timeout=1.5)
                    if r.ok is not None}
            token.undeclare()
            return seen

    assert "coop/alive/youbot1/servo" in tokens("youbot1", "coop/alive/youbot1/servo")
    assert "coop/alive/youbot1/servo" not in tokens("observer", "coop/alive/youbot1/servo")
    assert "coop/alive/observer/record" in tokens("observer", "coop/alive/observer/record")


def test_a_router_without_access_control_takes_anyone():
    endpoint = free_loopback_endpoint()
    with open_router([endpoint]), open_session(ZenohSettings(connect=(endpoint,))) as s:
        assert isinstance(s, zenoh.Session)


def test_handover_router_applies_access_control_with_users(tmp_path):
    import os
    import signal
    import subprocess
    import sys

    endpoint = free_loopback_endpoint()
    proc = subprocess.Popen([sys.executable, "-m", "handover", "router", "--listen", endpoint,
                             "--users", str(ROOT / "deploy" / "zenoh-users.txt")], cwd=ROOT,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        with open_session(settings(endpoint, "observer")) as s:  # retries while it starts
            assert isinstance(s, zenoh.Session)
        with pytest.raises(RouterUnreachable):
            open_session(ZenohSettings(connect=(endpoint,), connect_timeout_s=0.5))
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, out


def test_up_gives_each_child_its_identity_never_the_callers(monkeypatch):
    from handover.access import PASSWORD_ENV, USER_ENV, identity_env
    from handover.launcher import child_env
    from handover.processes import PROCESS_TABLE

    monkeypatch.setenv(USER_ENV, "observer")  # the README's export for tools
    monkeypatch.setenv(PASSWORD_ENV, "observer-demo")
    env = child_env(["tcp/127.0.0.1:7447"], "coop")
    assert USER_ENV not in env and PASSWORD_ENV not in env
    ids = {p.name: identity_env(p.identity)[USER_ENV] for p in PROCESS_TABLE}
    assert ids["sim"] == "sim" and ids["arm-youbot1"] == "youbot1"
    assert ids["perception-youbot2"] == "youbot2" and ids["dashboard"] == "dashboard"
    with pytest.raises(ValueError, match="unknown identity"):
        identity_env("intruder")
