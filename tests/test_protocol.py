"""Keys, messages, encodings, the session helper and `handover schema`."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh
from _support import ROOT, free_port

from protocol import codec
from protocol import messages as m
from protocol.catalog import catalog, model_for_key
from protocol.keys import ROBOTS, Keys
from protocol.session import RouterUnreachable, ZenohSettings, declare_alive, open_session


def test_every_key_under_root_and_robot_checked():
    k = Keys("lab/pair2")
    for e in catalog(k):
        assert e.key.startswith("lab/pair2/")
        zenoh.KeyExpr(e.key)  # a valid key expression
    assert k.base_cmd("youbot1") == "lab/pair2/youbot1/base/cmd"
    assert k.link("youbot1", "youbot2") == "lab/pair2/link/youbot1/youbot2"
    with pytest.raises(ValueError, match="unknown robot"):
        k.base_cmd("youbot3")
    with pytest.raises(ValueError, match="invalid key root"):
        Keys("coop/**")


def test_catalog_covers_design_keys_and_finds_models():
    k = Keys()
    assert model_for_key(k.camera_rgb("youbot2")).model is m.ImageHeader
    assert model_for_key(k.base_cmd("youbot1")).model is m.BaseCommand
    assert model_for_key(k.link("youbot2", "youbot1")).model is m.LinkWord
    assert model_for_key("coop/unknown/thing") is None
    suffixes = {"camera/rgb", "camera/depth", "camera/info", "laser/scan", "joints/state",
                "base/odom", "base/cmd", "arm/goal", "arm/status", "arm/cmd", "gripper/cmd",
                "perception/object", "perception/markers", "servo/error", "agent/state"}
    for robot in ROBOTS:
        for s in suffixes:
            assert model_for_key(f"coop/{robot}/{s}") is not None, s


def test_messages_reject_bad_values():
    with pytest.raises(ValueError):
        m.BaseCommand(stamp=0.0, wheel_speeds_radps=(math.nan, 0, 0, 0))
    with pytest.raises(ValueError):
        m.BaseCommand(stamp=0.0, wheel_speeds_radps=(0, 0, 0))
    with pytest.raises(ValueError):
        m.BaseCommand(stamp=0.0, wheel_speeds_radps=(1e6, 0, 0, 0))
    with pytest.raises(ValueError):
        m.SimControl(command="reset")
    with pytest.raises(ValueError):
        m.SimControl(command="pause", seed=3)
    with pytest.raises(ValueError, match="joint 2"):
        m.ArmCommand(stamp=0.0, q_rad=(0.0, 3.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="opening"):
        m.GripperCommand(stamp=0.0, opening_m=0.2, max_force_n=5.0)
    assert m.SimControl(command="reset", seed=4).seed == 4


@pytest.mark.parametrize("model, payload", [
    # A blob 1e308 m away (it made youBot_2's servo divide into infinity and die).
    (m.PerceptionObject, {"stamp": 1.0, "tick": 30, "frame_seq": 1, "latency_s": 0.0, "blob": {
        "centroid_px": [160, 120], "area_px": 50, "bbox_px": [150, 110, 20, 20],
        "depth_m": 1e308}}),
    # A focal length of 0 (a division by zero in the servo's camera geometry).
    (m.CameraInfo, {"stamp": 1.0, "seq": 1, "tick": 30, "frame": "youbot2/camera", "width": 320,
                    "height": 240, "fx_px": 0.0, "fy_px": 290.0, "cx_px": 159.5, "cy_px": 119.5,
                    "hfov_deg": 57.0, "vfov_deg": 45.0, "depth_min_m": 0.8, "depth_max_m": 3.5,
                    "rate_hz": 15.0}),
    # A bool for a seed (it reset the sim to seed 1).
    (m.SimControl, {"command": "reset", "seed": True}),
])
def test_schema_valid_looking_but_absurd_messages_are_refused_at_decoding(model, payload):
    import json

    from protocol import codec

    with pytest.raises(codec.DecodeError):
        codec.decode(model, json.dumps(payload).encode())
    good = dict(payload)
    if model is m.SimControl:
        good["seed"] = 1
    elif model is m.CameraInfo:
        good["fx_px"] = 290.0
    else:
        good["blob"] = {**payload["blob"], "depth_m": 1.2}
    codec.decode(model, json.dumps(good).encode())  # the same with a sensible value passes


def test_codec_json_round_trip_and_errors():
    cmd = m.BaseCommand(stamp=1.5, wheel_speeds_radps=(1, -1, 1, -1))
    assert codec.decode(m.BaseCommand, codec.encode(cmd)) == cmd
    with pytest.raises(codec.DecodeError, match="exceeds"):
        codec.decode(m.BaseCommand, b" " * (codec.MAX_JSON_BYTES + 1))
    with pytest.raises(codec.DecodeError, match="BaseCommand"):
        codec.decode(m.BaseCommand, b"{not json")
    with pytest.raises(codec.DecodeError, match="Extra inputs"):
        codec.decode(m.BaseCommand, b'{"stamp":0,"wheel_speeds_radps":[0,0,0,0],"x":1}')


def test_codec_images():
    rgb = np.random.default_rng(0).integers(0, 255, (12, 16, 3), dtype=np.uint8)
    h = m.ImageHeader(stamp=0.1, seq=3, tick=2, width=16, height=12, encoding="rgb8",
                      frame="youbot1/camera_optical")
    payload, att = codec.encode_image(h, rgb)
    img = codec.decode_image(payload, att)
    assert img.header == h and np.array_equal(img.pixels, rgb)
    depth = np.full((12, 16), 1234, np.uint16)
    hd = h.model_copy(update={"encoding": "mono16"})
    img = codec.decode_image(*codec.encode_image(hd, depth))
    assert img.pixels[5, 5] == 1234
    with pytest.raises(codec.DecodeError, match="bytes"):
        codec.decode_image(payload[:-1], att)
    with pytest.raises(ValueError):
        codec.encode_image(h, depth)


def test_session_pubsub_and_liveliness(client_settings):
    keys = client_settings.keys
    with open_session(client_settings) as a, open_session(client_settings) as b:
        sub = b.declare_subscriber(keys.clock)
        with declare_alive(a, keys, "youbot1", "servo"):
            time.sleep(0.3)
            codec.put_json(a, keys.clock, m.Clock(stamp=0.5, tick=15, dt_s=1 / 30, episode=0))
            got = codec.decode_sample(m.Clock, sub.recv())
            assert got.tick == 15
            alive = [str(r.ok.key_expr) for r in b.liveliness().get(keys.alive_all, timeout=2)]
            assert alive == ["coop/alive/youbot1/servo"]
        time.sleep(0.3)
        assert [r.ok for r in b.liveliness().get(keys.alive_all, timeout=1)] == []


def test_missing_router_is_a_clear_error():
    s = ZenohSettings(connect=(f"tcp/127.0.0.1:{free_port()}",), connect_timeout_s=0.3)
    with pytest.raises(RouterUnreachable, match="no Zenoh router answered"):
        open_session(s)


def run_cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "handover", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def test_cli_missing_router_exit_code_and_message():
    port = free_port()
    r = run_cli("sim", "--connect", f"tcp/127.0.0.1:{port}", "--connect-timeout", "0.3")
    assert r.returncode == 2
    assert "no Zenoh router answered" in r.stderr and str(port) in r.stderr


def test_cli_bad_arguments():
    r = run_cli("sim", "--camera-size", "big")
    assert r.returncode != 0 and "--camera-size" in r.stderr
    r = run_cli("sim", "--camera-hz", "100")
    assert r.returncode != 0 and "camera_hz" in r.stderr
    r = run_cli("nonsense")
    assert r.returncode == 2


def test_schema_command_lists_every_message():
    r = run_cli("schema")
    assert r.returncode == 0, r.stderr
    entries = json.loads(r.stdout)
    assert {e["key"] for e in entries} == {e.key for e in catalog()}
    for e in entries:
        assert e["schema"]["type"] == "object" and "properties" in e["schema"]
    cmd = next(e for e in entries if e["key"] == "coop/*/base/cmd")
    assert cmd["message"] == "BaseCommand"
    assert "wheel_speeds_radps" in cmd["schema"]["properties"]


def test_the_clock_follower_refuses_jumps_and_takes_a_sim_that_moved_on_while_stopped():
    from protocol.clock import MAX_TICK_STEP, ClockFollower

    def clock(episode, tick):
        return m.Clock(stamp=tick / 30.0, tick=tick, dt_s=1 / 30, episode=episode)

    f = ClockFollower()
    assert f.check(clock(2, 500)) is None  # the first, as it comes
    assert f.check(clock(2, 501)) is None and f.check(clock(2, 499)) is None  # late: let by
    assert f.latest.tick == 501
    assert "jumps" in f.check(clock(2, 501 + MAX_TICK_STEP + 1))
    assert "only the next episode" in f.check(clock(5, 0))  # not in a row with the one before
    assert "a reset starts at 0" in f.check(clock(3, 4000))
    assert f.check(clock(3, 0)) is None  # the next episode
    # Stopped for a minute: the sim's clocks, two in a row, are taken again.
    assert f.check(clock(3, 1800)) is not None
    assert f.check(clock(3, 1801)) is None and f.latest.tick == 1801
