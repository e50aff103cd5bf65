"""One way to load a service's typed config: a JSON file, then one flag per field, then bounds.

Every robot service has one frozen pydantic model of its settings (``ArmConfig``,
``PerceptionConfig``, ``ServoConfig``); this module turns any such model into command-line
flags and back::

    add_config_arguments(parser, ArmConfig, "arm")       # at parser build time
    config = config_from_args(args, ArmConfig, "arm")    # once, at the edge

The flags of service ``S`` with model ``M`` (all in one argument group, ``handover S -h``):

- ``--S-config FILE``: a JSON object of ``M``'s fields, applied first. A nested model may be
  given in part (``{"gains_x": {"kp": 0.002}}``): what it leaves out keeps its default. An
  unknown field, bad JSON or a missing file is an error that names the file.
- one flag per field, ``--field-name`` for ``field_name``; a nested model (pydantic, or a
  stdlib dataclass) is flattened to ``--field-subfield`` (``gains_x.kp`` -> ``--gains-x-kp``).
  Tuples and lists are comma-separated (``--stow-q-youbot1-rad 0,0.5,-1,0.5,0``), bools
  ``on|off`` (or ``true|false``, ``yes|no``, ``1|0``), ``X | None`` also takes ``none``, and a
  ``Literal`` gives the flag its choices. Help shows the field's description (the attribute
  docstring with ``use_attribute_docstrings``), the unit read from the name's suffix
  (``_m``, ``_rad``, ``_mps``, ``_s``, ... :data:`UNITS`) and the default.
- ``aliases``: extra flag names kept for compatibility, each for one field (an extra option
  string of that field's flag) or for several (``--hue MIN MAX`` sets two fields).

Precedence: flags > file > the model's defaults. The model is built once from all of it, so a
bad or out-of-bounds value anywhere exits (``SystemExit("handover S: invalid settings: ...")``
with pydantic's reason and the flag or file entry it came from) and nothing is half-applied.

Argument destinations are prefixed per service (``args.arm__present_tcp_height_m``), so they
never clash with a service's other flags; a flag *name* already taken in the parser (the
servo's ``--link-loss``, the shared ``--robot``, the Zenoh ``--config``) raises ``ValueError``
when the flags are added, naming the field: rename the field.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import json
import math
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, TypeAdapter, ValidationError
from pydantic_core import PydanticUndefined

__all__ = ["UNITS", "add_config_arguments", "config_from_args", "flag_name"]

M = TypeVar("M", bound=BaseModel)

UNITS: tuple[tuple[str, str], ...] = (
    ("_per_s", "1/s"), ("_radps", "rad/s"), ("_mps", "m/s"), ("_rad", "rad"), ("_deg", "deg"),
    ("_mm", "mm"), ("_m", "m"), ("_s", "s"), ("_n", "N"), ("_hz", "Hz"), ("_px", "px"),
    ("_kg", "kg"),
)
"""Name suffix -> unit shown in a flag's help (the project's convention: units in names);
the first suffix that matches wins, so longer ones come first."""

_MISSING: Any = object()
_NULLS = ("none", "null")


def flag_name(path: Sequence[str]) -> str:
    """The flag of a field path: ``("gains_x", "kp")`` -> ``--gains-x-kp``."""
    return "--" + "-".join(p.replace("_", "-") for p in path)


# -- the fields of a model, flattened -------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class _Leaf:
    path: tuple[str, ...]
    annotation: Any
    default: Any
    description: str | None

    @property
    def dotted(self) -> str:
        return ".".join(self.path)

    @property
    def flag(self) -> str:
        return flag_name(self.path)

    def dest(self, service: str) -> str:
        return f"{service}__" + "__".join(self.path)


def _nested(annotation: Any) -> type | None:
    """The model or dataclass type a field holds, if it holds one (not a union of them)."""
    if isinstance(annotation, type) and (issubclass(annotation, BaseModel)
                                         or dataclasses.is_dataclass(annotation)):
        return annotation
    return None


def _fields(cls: type) -> dict[str, tuple[Any, Any, str | None]]:
    """name -> (annotation, default or _MISSING, description) of a pydantic model or
    dataclass."""
    if issubclass(cls, BaseModel):
        out = {}
        for name, f in cls.model_fields.items():
            default = f.get_default(call_default_factory=True)
            out[name] = (f.annotation, _MISSING if default is PydanticUndefined else default,
                         f.description)
        return out
    hints = typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = _MISSING
        out[f.name] = (hints[f.name], default, None)
    return out


def _leaves(cls: type, prefix: tuple[str, ...] = (), parent_default: Any = _MISSING
            ) -> list[_Leaf]:
    out: list[_Leaf] = []
    for name, (annotation, default, description) in _fields(cls).items():
        if parent_default is not _MISSING:  # a nested field's default is its parent default's
            default = getattr(parent_default, name, default)
        sub = _nested(annotation)
        if sub is not None:
            out += _leaves(sub, (*prefix, name), default if default is not None else _MISSING)
        else:
            out.append(_Leaf((*prefix, name), annotation, default, description))
    return out


# -- the kinds of values a flag takes --------------------------------------------------------
def _strip_optional(annotation: Any) -> tuple[Any, bool]:
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        args = typing.get_args(annotation)
        rest = [a for a in args if a is not type(None)]
        if len(rest) < len(args):
            return (rest[0] if len(rest) == 1 else annotation), True
    return annotation, False


def _is_sequence(annotation: Any) -> bool:
    return typing.get_origin(annotation) in (tuple, list, set, frozenset) or annotation in (
        tuple, list, set, frozenset)


def _literal_values(annotation: Any) -> tuple[Any, ...] | None:
    return typing.get_args(annotation) if typing.get_origin(annotation) is typing.Literal \
        else None


def _format(value: Any) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, float):
        return "inf" if value == math.inf else "-inf" if value == -math.inf else f"{value:.6g}"
    if isinstance(value, (tuple, list, set, frozenset)):
        return ",".join(_format(v) for v in value)
    if value is None:
        return "none"
    return str(value)


def _unit(name: str) -> str | None:
    return next((unit for suffix, unit in UNITS if name.endswith(suffix)), None)


def _help(leaf: _Leaf) -> str:
    parts = []
    unit = _unit(leaf.path[-1])
    if unit:
        parts.append(unit)
    parts.append("required" if leaf.default is _MISSING else f"default {_format(leaf.default)}")
    text = f"({', '.join(parts)})"
    if leaf.description:
        first = " ".join(leaf.description.split())
        cut = first.find(". ")
        first = first[:cut + 1] if cut >= 0 else first
        text = f"{first} {text}"
    return text.replace("``", "").replace("%", "%%")  # argparse %-formats help strings


def _metavar(annotation: Any) -> str | None:
    inner, _ = _strip_optional(annotation)
    if _literal_values(inner) is not None:
        return None  # argparse shows the choices
    if inner is bool:
        return "on|off"
    if _is_sequence(inner):
        return "A,B,.."
    if inner is int:
        return "N"
    if inner is float:
        return "X"
    return "VALUE"


def _convert(leaf: _Leaf, raw: str) -> Any:
    """A flag's string as the value pydantic validates (it converts "0.5", "on", "3")."""
    inner, nullable = _strip_optional(leaf.annotation)
    if nullable and raw.strip().lower() in _NULLS:
        return None
    literal = _literal_values(inner)
    if literal is not None:
        return next((v for v in literal if str(v) == raw), raw)
    if _is_sequence(inner):
        return [] if not raw.strip() else [part.strip() for part in raw.split(",")]
    return raw


class _StoreEach(argparse.Action):
    """An alias for several fields: its values go, in order, to their destinations."""

    def __init__(self, option_strings: list[str], dest: str, *, dests: Sequence[str],
                 **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=len(dests), default=argparse.SUPPRESS,
                         **kwargs)
        self.dests = tuple(dests)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        for dest, value in zip(self.dests, values, strict=True):
            setattr(namespace, dest, value)


def _file_dest(service: str) -> str:
    return f"{service}_settings_file"


# -- the public API ---------------------------------------------------------------------------
def add_config_arguments(parser: argparse.ArgumentParser, model_cls: type[BaseModel],
                         service: str, *,
                         aliases: Mapping[str, str | Sequence[str]] | None = None,
                         ) -> argparse._ArgumentGroup:
    """Add ``--<service>-config FILE`` and one flag per (flattened) field of ``model_cls`` to
    ``parser``, in a group of their own (see the module docstring).

    ``aliases`` maps an extra flag (``"--open"``) to the dotted path of the field it sets
    (``"open_px"``), or to several paths, whose values it then takes in order
    (``"--hue": ("hue_min_deg", "hue_max_deg")`` is ``--hue MIN MAX``). Raises ``ValueError``
    for a flag that is already taken in ``parser`` or an alias of an unknown field.
    """
    leaves = {leaf.dotted: leaf for leaf in _leaves(model_cls)}
    specs: list[tuple[tuple[str, ...], str, dict[str, Any]]] = [(
        (f"--{service}-config",), "the settings file",
        dict(dest=_file_dest(service), type=Path, default=None, metavar="FILE",
             help=f"JSON object of {model_cls.__name__} fields, applied before the flags (a "
                  "nested object keeps the defaults it leaves out)"))]
    extra: dict[str, list[str]] = {}
    groups: list[tuple[str, list[_Leaf]]] = []
    for flag, targets in (aliases or {}).items():
        paths = (targets,) if isinstance(targets, str) else tuple(targets)
        unknown = [p for p in paths if p not in leaves]
        if unknown or not paths:
            raise ValueError(f"{service} settings: alias {flag} for unknown field(s) "
                             f"{', '.join(unknown) or '(none)'} of {model_cls.__name__}")
        if len(paths) == 1:
            extra.setdefault(paths[0], []).append(flag)
        else:
            groups.append((flag, [leaves[p] for p in paths]))
    for leaf in leaves.values():
        literal = _literal_values(_strip_optional(leaf.annotation)[0])
        specs.append(((leaf.flag, *extra.get(leaf.dotted, ())),
                      f"field {model_cls.__name__}.{leaf.dotted}",
                      dict(dest=leaf.dest(service), default=None,
                           metavar=_metavar(leaf.annotation), help=_help(leaf),
                           choices=[str(v) for v in literal] if literal is not None else None)))
    for flag, targets in groups:
        specs.append(((flag,), f"fields {', '.join(t.dotted for t in targets)}",
                      dict(action=_StoreEach, dest=f"{service}__alias_{flag.strip('-')}",
                           dests=[t.dest(service) for t in targets],
                           metavar=tuple(t.path[-1].upper() for t in targets),
                           help=f"shorthand for {' '.join(t.flag for t in targets)}")))
    # every name checked before any is added: a clash leaves the parser as it was
    taken = set(parser._option_string_actions)
    for flags, owner, _ in specs:
        for flag in flags:
            if flag in taken:
                raise ValueError(f"{service} settings: {flag} (for {owner}) is already a flag "
                                 "of this parser: rename the field")
            taken.add(flag)
    group = parser.add_argument_group(
        f"{service} settings ({model_cls.__name__})",
        f"flags > --{service}-config FILE > defaults; bounds are checked once all are applied")
    for flags, _, kwargs in specs:
        group.add_argument(*flags, **kwargs)
    return group


def config_from_args(args: argparse.Namespace, model_cls: type[M], service: str) -> M:
    """The ``model_cls`` that ``args`` describe: flags over the ``--<service>-config`` file
    over the defaults, validated once. Exits (``SystemExit``) with a message naming the flag or
    file entry and pydantic's reason when a value is bad or out of bounds, or when the file
    cannot be read, is not a JSON object, or names a field the model does not have.
    """
    prefix = f"handover {service}"
    path = getattr(args, _file_dest(service), None)
    from_file: dict[str, Any] = {} if path is None else _read_file(Path(path), model_cls,
                                                                   prefix, service)
    from_flags: dict[tuple[str, ...], str] = {}
    overrides: dict[str, Any] = _deep_merge({}, from_file)
    for leaf in _leaves(model_cls):
        raw = getattr(args, leaf.dest(service), None)
        if raw is None:
            continue
        from_flags[leaf.path] = raw
        node = overrides
        for part in leaf.path[:-1]:
            if not isinstance(node.get(part), dict):
                node[part] = {}
            node = node[part]
        node[leaf.path[-1]] = _convert(leaf, str(raw))
    try:
        return model_cls(**_fill_nested(model_cls, overrides))
    except ValidationError as exc:
        reasons = [_reason(err, from_flags, path, from_file) for err in exc.errors()]
        raise SystemExit(f"{prefix}: invalid settings: {'; '.join(reasons)}") from None


# -- the file, merging, messages ----------------------------------------------------------------
def _read_file(path: Path, model_cls: type, prefix: str, service: str) -> dict[str, Any]:
    where = f"{prefix}: --{service}-config {path}"
    try:
        text = path.read_text()
    except OSError as exc:
        raise SystemExit(f"{where}: {exc.strerror or exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SystemExit(f"{where}: not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise SystemExit(f"{where}: must be a JSON object of {model_cls.__name__} fields, not "
                         f"{type(data).__name__}")
    unknown = _unknown_keys(model_cls, data, ())
    if unknown:
        raise SystemExit(f"{where}: unknown field(s): {'; '.join(unknown)}")
    return data


def _unknown_keys(cls: type, data: dict[str, Any], prefix: tuple[str, ...]) -> list[str]:
    fields = _fields(cls)
    out = []
    for key, value in data.items():
        if key not in fields:
            close = difflib.get_close_matches(key, list(fields), n=1)
            hint = f" (did you mean {'.'.join((*prefix, close[0]))!r}?)" if close else ""
            out.append(f"{'.'.join((*prefix, key))!r} is not a field of {cls.__name__}{hint}")
            continue
        sub = _nested(fields[key][0])
        if sub is not None and isinstance(value, dict):
            out += _unknown_keys(sub, value, (*prefix, key))
    return out


def _deep_merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        elif isinstance(value, Mapping):
            out[key] = _deep_merge({}, value)
        else:
            out[key] = value
    return out


def _fill_nested(cls: type, overrides: dict[str, Any]) -> dict[str, Any]:
    """A nested model given in part keeps the rest of its field's default (the parent's, not
    the nested class's own defaults)."""
    fields = _fields(cls)
    out = dict(overrides)
    for name, value in overrides.items():
        if name not in fields or not isinstance(value, dict):
            continue
        annotation, default, _ = fields[name]
        sub = _nested(annotation)
        if sub is None:
            continue
        if default is not _MISSING and default is not None:
            out[name] = _deep_merge(TypeAdapter(sub).dump_python(default), value)
        else:
            out[name] = _fill_nested(sub, value)
    return out


def _reason(err: Mapping[str, Any], from_flags: Mapping[tuple[str, ...], str],
            path: Path | None, from_file: Mapping[str, Any]) -> str:
    """One pydantic error, named by the flag or file entry its value came from."""
    loc = tuple(str(p) for p in err["loc"])
    msg = err["msg"]
    for n in range(len(loc), 0, -1):
        if loc[:n] in from_flags:
            rest = "".join(f"[{p}]" for p in loc[n:])
            return f"{flag_name(loc[:n])}{rest} {from_flags[loc[:n]]}: {msg}"
    if not loc:
        return msg
    node: Any = from_file
    for part in loc:  # was it the file's value (or inside one, as a tuple's item)?
        if not isinstance(node, Mapping):
            break
        node = node.get(part, _MISSING)
    where = f"{path}: " if path is not None and node is not _MISSING else ""
    return f"{where}{'.'.join(loc)} = {err.get('input')!r}: {msg}"
