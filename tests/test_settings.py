"""The one settings loader (services/settings.py): a JSON file, flags, bounds, for any model;
and the arm's and perception's configs loaded through it, as eval records them."""

from __future__ import annotations

import argparse
import dataclasses
import json
from typing import Literal

import pytest
from pydantic import BaseModel, ConfigDict, Field

from services.arm.config import ArmConfig
from services.perception.config import FLAG_ALIASES, PerceptionConfig
from services.runtime import add_service_arguments
from services.settings import add_config_arguments, config_from_args, flag_name

SERVICE = "demo"


class Gains(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    kp: float = Field(1.0, ge=0.0, le=10.0)
    kd: float = Field(0.0, ge=0.0)
    u_max: float = Field(1.0, gt=0.0)


@dataclasses.dataclass(frozen=True)
class Limits:
    v_max_mps: float = 0.5
    w_max_radps: float = 1.0


class Demo(BaseModel):
    """A small model with every kind of field the loader flattens."""

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    gap_m: float = Field(0.10, ge=0.0, le=1.0)
    """Gap kept to the wall."""
    retries: int = Field(2, ge=0, le=10)
    enabled: bool = True
    pace: Literal["fast", "careful"] = "careful"
    marker: str = "place"
    heights_m: tuple[float, ...] = (0.05, 0.15)
    limit_s: float | None = None
    gains_x: Gains = Gains(kp=2.0, kd=0.3, u_max=0.2)
    """A nested model whose default differs from Gains' own defaults."""
    limits: Limits = Limits()


def parser_for(model=Demo, service=SERVICE, **kw) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="handover")
    add_config_arguments(p, model, service, **kw)
    return p


def load(argv: list[str], model=Demo, service=SERVICE, **kw):
    return config_from_args(parser_for(model, service, **kw).parse_args(argv), model, service)


def write(tmp_path, obj) -> str:
    path = tmp_path / "settings.json"
    path.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return str(path)


def test_no_flags_give_the_defaults():
    assert load([]) == Demo()


def test_one_flag_per_field_nested_flattened():
    c = load(["--gap-m", "0.25", "--retries", "5", "--enabled", "off", "--pace", "fast",
              "--marker", "youbot2/front", "--heights-m", "0.1, 0.2,0.3", "--limit-s", "4",
              "--gains-x-kp", "0.5", "--limits-v-max-mps", "0.3"])
    assert c.gap_m == 0.25 and c.retries == 5 and c.enabled is False and c.pace == "fast"
    assert c.marker == "youbot2/front" and c.heights_m == (0.1, 0.2, 0.3) and c.limit_s == 4.0
    # a nested flag changes that one value; the rest keeps the field's default (kd 0.3,
    # u_max 0.2), not the nested class's own (0.0, 1.0)
    assert c.gains_x == Gains(kp=0.5, kd=0.3, u_max=0.2)
    assert c.limits == Limits(v_max_mps=0.3, w_max_radps=1.0)


@pytest.mark.parametrize(("word", "value"), [("on", True), ("off", False), ("true", True),
                                             ("false", False)])
def test_bools_take_on_off_and_true_false(word, value):
    assert load(["--enabled", word]).enabled is value


def test_none_and_empty_tuple():
    assert load(["--limit-s", "4", "--limit-s", "none"]).limit_s is None
    assert load(["--heights-m", ""]).heights_m == ()


def test_literal_is_a_choice(capsys):
    with pytest.raises(SystemExit):
        load(["--pace", "reckless"])
    assert "invalid choice: 'reckless'" in capsys.readouterr().err


def test_file_then_flags_then_defaults(tmp_path):
    path = write(tmp_path, {"gap_m": 0.3, "retries": 7, "gains_x": {"kd": 0.9},
                            "heights_m": [0.2]})
    c = load(["--demo-config", path, "--retries", "1", "--gains-x-kp", "3"])
    assert c.gap_m == 0.3                # from the file
    assert c.retries == 1                # the flag beats the file
    assert c.gains_x == Gains(kp=3.0, kd=0.9, u_max=0.2)  # flag, file, field default
    assert c.heights_m == (0.2,) and c.pace == "careful"  # file; default


def test_an_out_of_bounds_flag_exits_with_the_flag_and_pydantics_reason():
    with pytest.raises(SystemExit) as exc:
        load(["--gap-m", "0.3", "--gains-x-kp", "11"])
    msg = str(exc.value)
    assert msg.startswith("handover demo: invalid settings: ")
    assert "--gains-x-kp 11: Input should be less than or equal to 10" in msg
    assert "gap" not in msg  # the good value is not reported (and nothing is returned)


def test_a_bad_value_names_the_flag():
    with pytest.raises(SystemExit, match=r"--retries x: Input should be a valid integer"):
        load(["--retries", "x"])
    with pytest.raises(SystemExit, match=r"--heights-m\[1\] 0.1,y: Input should be a valid"):
        load(["--heights-m", "0.1,y"])


def test_a_bad_value_in_the_file_names_the_file(tmp_path):
    path = write(tmp_path, {"gains_x": {"u_max": -1}})
    with pytest.raises(SystemExit, match=r"invalid settings: .*settings.json: gains_x.u_max = -1:"
                                         r" Input should be greater than 0"):
        load(["--demo-config", path])
    # a flag that fixes the file's bad value wins
    assert load(["--demo-config", path, "--gains-x-u-max", "0.1"]).gains_x.u_max == 0.1


def test_unknown_fields_in_the_file_are_refused(tmp_path):
    with pytest.raises(SystemExit, match=r"unknown field.*'gap' is not a field of Demo "
                                         r"\(did you mean 'gap_m'\?\)"):
        load(["--demo-config", write(tmp_path, {"gap": 0.2})])
    with pytest.raises(SystemExit, match=r"'gains_x.ki' is not a field of Gains"):
        load(["--demo-config", write(tmp_path, {"gains_x": {"ki": 0.2}})])


@pytest.mark.parametrize(("content", "reason"), [("{gap_m: 1", "not valid JSON"),
                                                 ("[1, 2]", "must be a JSON object of Demo")])
def test_bad_json_is_refused(tmp_path, content, reason):
    with pytest.raises(SystemExit, match=f"handover demo: --demo-config .*: {reason}"):
        load(["--demo-config", write(tmp_path, content)])


def test_a_missing_file_is_refused(tmp_path):
    with pytest.raises(SystemExit, match="No such file"):
        load(["--demo-config", str(tmp_path / "nowhere.json")])


def test_help_shows_unit_default_and_description():
    text = parser_for().format_help()
    assert "--gap-m X" in text and "Gap kept to the wall. (m, default 0.1)" in text
    assert "--heights-m A,B,.." in text and "(m, default 0.05,0.15)" in text
    assert "--enabled on|off" in text and "--pace {fast,careful}" in text
    assert "--limits-w-max-radps X" in text and "(rad/s, default 1)" in text
    assert "(default 0.3)" in text  # gains_x.kd: its parent's default
    assert flag_name(("gains_x", "u_max")) == "--gains-x-u-max"


def test_destinations_are_prefixed_and_flag_clashes_are_refused():
    p = argparse.ArgumentParser()
    add_service_arguments(p)
    p.add_argument("--link-loss", type=float, default=0.0)
    add_config_arguments(p, Demo, SERVICE)
    args = p.parse_args(["--robot", "youbot1", "--retries", "3", "--link-loss", "0.1"])
    assert args.demo__retries == "3" and args.link_loss == 0.1 and args.robot == "youbot1"

    class Clash(BaseModel):
        link_loss: float = 0.0

    class ZenohClash(BaseModel):
        mode: str = "fast"  # the shared Zenoh flags have --mode

    with pytest.raises(ValueError, match="--link-loss .*Clash.link_loss.* already a flag"):
        add_config_arguments(p, Clash, "other")
    with pytest.raises(ValueError, match="--mode .*ZenohClash.mode.* already a flag"):
        add_config_arguments(p, ZenohClash, "other")
    assert "--other-config" not in p.format_help()  # nothing added by the refused calls
    with pytest.raises(ValueError, match="--demo-config .*the settings file.* already a flag"):
        add_config_arguments(p, Gains, SERVICE)  # one settings group per service


def test_aliases_set_the_same_fields():
    aliases = {"--gap": "gap_m", "--gain": ("gains_x.kp", "gains_x.kd")}
    assert load(["--gap", "0.4", "--gain", "1", "2"], aliases=aliases) == Demo(
        gap_m=0.4, gains_x=Gains(kp=1.0, kd=2.0, u_max=0.2))
    # the later of two flags for one field wins, as with any flag given twice
    assert load(["--gain", "1", "2", "--gains-x-kp", "5"], aliases=aliases).gains_x.kp == 5.0
    with pytest.raises(ValueError, match="alias --ki for unknown field"):
        parser_for(aliases={"--ki": "gains_x.ki"})


# -- the services' configs through it ----------------------------------------------------------
def test_perception_keeps_its_documented_flags():
    c = load(["--hue", "210", "250", "--saturation-min", "0.5", "--value-min", "0.2",
              "--open", "3", "--close", "5", "--min-area", "12", "--decoder", "zbar",
              "--qr-upscale", "1", "--corner-window-px", "7"],
             PerceptionConfig, "perception", aliases=FLAG_ALIASES)
    assert c == PerceptionConfig(hue_min_deg=210, hue_max_deg=250, saturation_min=0.5,
                                 value_min=0.2, open_px=3, close_px=5, min_area_px=12,
                                 decoder="zbar", qr_upscale=1, corner_window_px=7)
    with pytest.raises(SystemExit, match="handover perception: invalid settings: Value error, "
                                         "hue_min_deg must not exceed hue_max_deg"):
        load(["--hue", "250", "210"], PerceptionConfig, "perception", aliases=FLAG_ALIASES)


def test_every_numeric_perception_field_is_bounded():
    for name, field in PerceptionConfig.model_fields.items():
        if field.annotation in (int, float):
            bounds = {type(m).__name__ for m in field.metadata}
            assert bounds & {"Ge", "Gt"} and bounds & {"Le", "Lt"}, name


def test_the_services_parsers_and_evals_provenance_use_the_loader(tmp_path):
    from handover.cli import build_parser
    from sim_server.evaluate import EvalConfig, effective_configs

    path = write(tmp_path, {"present_tcp_height_m": 0.5})
    argv = ["arm", "--robot", "youbot1", "--arm-config", path, "--lift-height-m", "0.2"]
    c = config_from_args(build_parser(argv).parse_args(argv), ArmConfig, "arm")
    assert c.present_tcp_height_m == 0.5 and c.lift_height_m == 0.2

    configs = effective_configs(EvalConfig())
    for robot in ("youbot1", "youbot2"):
        assert configs[f"arm-{robot}"] == ArmConfig().model_dump(mode="json")
        assert configs[f"perception-{robot}"] == PerceptionConfig().model_dump(mode="json")
