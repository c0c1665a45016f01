"""The schema engine: frozen dataclasses are the one schema of a config; YAML in, YAML out; ``key=value`` overrides.

A schema is a frozen dataclass whose fields each carry a docstring (the string literal under it): that is the
documentation, printed by ``softac keys`` (:func:`field_docs`). :func:`build` makes a schema from plain data,
checking each value against its type, its ``Literal`` choices and its range (:func:`bounded`), then the rules of
:func:`add_rules` over the built section; a bad value stops with one line (:class:`ConfigError`). Nothing here
knows a task or a learner: their schemas live beside their owners (``softac.envs.options``, the task families'
modules, ``softac.config``), which assemble the whole config.
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import inspect
import math
import re
import typing
from dataclasses import field
from pathlib import Path
from typing import Any, Callable, Literal

import yaml


class ConfigError(ValueError):
    """A config problem, worded as one line for the user (key, what was wrong, what is valid)."""


def bounded(default, lo=None, hi=None, *, lo_open=False, inf_ok=False):
    """A field with a numeric range, checked at build time (``lo_open``: ``lo`` itself is invalid); a list field's
    range holds for each of its numbers. Every float field, bounded or not, refuses nan, and inf unless ``inf_ok``
    (its docstring then says what inf means)."""
    return field(default=default, metadata={"lo": lo, "hi": hi, "lo_open": lo_open, "inf_ok": inf_ok})


def own_default(base, name: str, default):
    """A learner's own default for the setting ``name`` that ``base`` declares: the base's type, range and
    docstring, only the value changed (the annotation is repeated because dataclasses need it)."""
    return field(default=default, metadata=base.__dataclass_fields__[name].metadata)



def field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a dataclass, read from its source and its bases' (where a class and
    its base both document a field, the class's own docstring wins)."""
    docs = {}
    for klass in reversed(cls.__mro__):
        if "__dataclass_fields__" not in vars(klass):
            continue
        body = ast.parse(inspect.getsource(klass)).body[0].body
        for node, nxt in zip(body, body[1:] + [None]):
            if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(getattr(nxt, "value", None), ast.Constant):
                docs[node.target.id] = " ".join(str(nxt.value.value).split())
    return docs


def describe(tp) -> str:
    """A field's type in words, as ``softac keys`` and the errors give it (``one of 'relu', 'tanh'``)."""
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return " or ".join(describe(a) for a in args) + (" or null" if type(None) in typing.get_args(tp) else "")
    if origin is tuple:
        return f"a list of {describe(typing.get_args(tp)[0])}"
    return getattr(tp, "__name__", str(tp))


def coerce(value, tp, key):
    """Check ``value`` against type ``tp``; return it converted (lists to tuples, ints to floats)."""
    origin = typing.get_origin(tp)
    bad = ConfigError(f"{key}: expected {describe(tp)}, got {value!r}")
    if origin is typing.Union:
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return coerce(value, a, key)
            except ConfigError:
                pass
        raise bad
    if origin is Literal:
        if isinstance(value, bool) and {"on", "off"} <= set(typing.get_args(tp)):
            value = "on" if value else "off"  # YAML 1.1 reads a bare on / off (and yes / no) as a bool
        if value not in typing.get_args(tp):
            close = difflib.get_close_matches(str(value), [str(a) for a in typing.get_args(tp)], 1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(f"{key}: {value!r} is not valid; expected {describe(tp)}{hint}")
        return value
    if origin is tuple:
        if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
            raise bad
        (inner, *_) = typing.get_args(tp)
        return tuple(coerce(v, inner, f"{key}[{i}]") for i, v in enumerate(value))
    if tp in (int, float) and isinstance(value, str):
        # YAML 1.1 reads 1e-3 (no dot) as a string; users mean a number.
        try:
            value = float(value)
        except ValueError:
            raise bad from None
    if tp is bool:
        if not isinstance(value, bool):
            raise bad
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise bad
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        try:
            return float(value)
        except OverflowError:  # an integer beyond any float
            raise bad from None
    if tp is str:
        if not isinstance(value, str):
            raise bad
        return value
    if tp is dict:
        if not isinstance(value, dict):
            raise bad
        return dict(value)
    return value


def unknown_key(key: str, valid) -> ConfigError:
    """The error for ``key`` where only ``valid`` keys may stand, with the closest valid one as a hint."""
    name = key.rsplit(".", 1)[-1]
    close = difflib.get_close_matches(name, list(valid), 1)
    hint = f"did you mean {close[0]!r}? " if close else ""
    return ConfigError(f"unknown key {key!r}: {hint}valid keys here: {', '.join(sorted(valid))}")


def build(cls, data: dict, prefix: str):
    """The schema ``cls`` built from the mapping ``data``, every value checked (its type, choices, range, the
    rules); an error names the key as ``prefix`` + field (``algo.tau``)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'}: expected a mapping of keys, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for k in data:
        if k not in fields:
            raise unknown_key(prefix + str(k), fields)
    kwargs = {}
    for name, f in fields.items():
        if name not in data:
            continue
        key = prefix + name
        tp = hints[name]
        if dataclasses.is_dataclass(tp):
            kwargs[name] = build(tp, data[name], key + ".")
            continue
        if "build" in f.metadata:  # a field whose schema its value picks (the config's algo by algo.name)
            kwargs[name] = f.metadata["build"](data[name])
            continue
        value = coerce(data[name], tp, key)
        for i, number in enumerate(value if isinstance(value, tuple) else (value,)):
            check_range(number, f"{key}[{i}]" if isinstance(value, tuple) else key, f.metadata)
        kwargs[name] = value
    section = cls(**kwargs)
    for owner, holds, valid in _RULES:
        if isinstance(section, owner) and not holds(section):
            raise ConfigError(valid.format(p=prefix, **{k: to_dict(getattr(section, k)) for k in fields}))
    return section


def range_text(meta) -> str | None:
    """A ``bounded`` field's range as ``[lo, hi]`` (``(`` where open, inf where unbounded); None for no range."""
    lo, hi, lo_open, inf_ok = (meta.get(k) for k in ("lo", "hi", "lo_open", "inf_ok"))
    if lo is None and hi is None:
        return None
    return (f"{'(' if lo_open or lo is None else '['}{'-inf' if lo is None else lo}, "
            f"{'inf' if hi is None else hi}{']' if hi is not None or inf_ok else ')'}")


def check_range(value, key: str, meta) -> None:
    """A number within its field's range (``bounded``); a float also finite (inf only where ``inf_ok``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    lo, hi, lo_open, inf_ok = (meta.get(k) for k in ("lo", "hi", "lo_open", "inf_ok"))
    rng = range_text(meta) or "(-inf, inf)"
    if math.isnan(value) or (math.isinf(value) and not inf_ok):
        valid = rng if (lo, hi) != (None, None) else "a finite number"
        raise ConfigError(f"{key}: {value!r} is not a finite number; valid: {valid}")
    if (lo is not None and (value <= lo if lo_open else value < lo)) or (hi is not None and value > hi):
        raise ConfigError(f"{key}: {value!r} is out of range; valid: {rng}")


# What one field's range cannot say, as rules over a built section: (section, holds, what is valid), checked by

# What one field's range cannot say, as rules over a built section: (section, holds, what is valid), checked by
# `build` (a base's rules hold for its subclasses); the message names keys as {p}key and values as {key}.
Rule = tuple[type, Callable[[Any], bool], str]
_RULES: list[Rule] = []


def add_rules(rules: typing.Iterable[Rule]) -> None:
    """Declare rules over built sections, checked by every :func:`build` from now on (each rule once)."""
    _RULES.extend(r for r in rules if r not in _RULES)



def flatten(data: dict, prefix: str = "") -> dict:
    """A nested config mapping as ``{dotted.key: value}`` (``env.kwargs`` and empty mappings stay one value)."""
    out = {}
    for k, v in data.items():
        if isinstance(v, dict) and v and k != "kwargs":
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def to_dict(obj) -> Any:
    """A config as plain YAML-able data (tuples become lists)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (tuple, list)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


# --------------------------------------------------------------------------- env keys of older versions


class DuplicateKeyError(yaml.constructor.ConstructorError):
    """A key given twice in one YAML mapping."""


class UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing a key given twice in one mapping: plain PyYAML keeps the last value
    silently, so a setting written twice in a long file would take whichever came later without a word."""

    def construct_mapping(self, node, deep=False):
        first: dict = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue  # `<<: *base` keys are overridden on purpose
            key = self.construct_object(key_node, deep=True)
            try:
                if key in first:
                    raise DuplicateKeyError(None, None, f"key {key!r} is given twice (first on line "
                                            f"{first[key] + 1})", key_node.start_mark)
                first[key] = key_node.start_mark.line
            except TypeError:  # an unhashable key: the base class says so
                continue
        return super().construct_mapping(node, deep)


def load_yaml(text: str):
    """YAML text as data, as ``yaml.safe_load`` reads it but refusing duplicate keys (``UniqueKeyLoader``)."""
    return yaml.load(text, Loader=UniqueKeyLoader)  # noqa: S506 (a SafeLoader)


def read_yaml(path: Path, empty_ok: bool = False) -> dict:
    """A YAML file's top-level mapping; any file that is not one (unreadable, invalid, a duplicate key, empty
    unless ``empty_ok``) is one line."""
    try:
        raw = Path(path).read_bytes()
        text = raw.decode()
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a YAML file") from None
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise ConfigError(f"{path}, line {line}: not a YAML file (not UTF-8 text: byte {e.start})") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot be read ({e.strerror or e})") from None
    try:
        data = load_yaml(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark else ""
        raise ConfigError(f"{path}: not valid YAML{where}: {getattr(e, 'problem', e)}") from None
    if data is None and not empty_ok:
        # Training the defaults in its place would run 100k steps of something nobody asked for.
        raise ConfigError(f"{path}: the file holds no settings (it is empty or only comments); give at least "
                          f"`extends: PRESET` or one key")
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return data


def merge(base: dict, over: dict) -> dict:
    """``over`` laid over ``base``, section by section (``kwargs`` and other values are replaced whole)."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and k != "kwargs":
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out



def parse_override(text: str) -> tuple[list[str], Any]:
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected key=value, e.g. algo.batch_size=512")
    key, raw = text.split("=", 1)
    try:
        value = load_yaml(raw) if raw.strip() else ""
    except DuplicateKeyError as e:
        raise ConfigError(f"override {text!r}: {e.problem}") from None
    except yaml.YAMLError:
        value = raw
    return key.strip().split("."), value



_ERROR_KEY = re.compile(r"^(?:unknown key '([\w.]+)'|([\w.]+)(?:\[\d+\])?(?::| = | is | with ))")


def in_file(error: ConfigError, name_or_path: str, overrides=()) -> ConfigError:
    """``error`` (a config's one line, which begins with the key it is about) prefixed with the YAML file and line
    that set that key, where the file ``name_or_path`` sets it and no override does; else ``error`` itself."""
    m = _ERROR_KEY.match(str(error))
    path = Path(name_or_path)
    if not m or path.suffix not in (".yaml", ".yml") or not path.is_file():
        return error
    key = m.group(1) or m.group(2)
    given = {(o.split("=", 1)[0] if isinstance(o, str) else o[0]).strip() for o in overrides}
    if any(g == key or key.startswith(g + ".") or g.startswith(key + ".") for g in given):
        return error
    line = key_line(path, key)
    return type(error)(f"{path}, line {line}: {error}") if line else error


def key_line(path: Path, key: str) -> int | None:
    """The line of ``path`` (a YAML file) where the dotted ``key`` is set (the deepest part of it the file has)."""
    try:
        node = yaml.compose(Path(path).read_text(), Loader=yaml.SafeLoader)
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return None
    line = None
    for part in key.split("."):
        if not isinstance(node, yaml.MappingNode):
            break
        found = next(((k, v) for k, v in node.value if getattr(k, "value", None) == part), None)
        if found is None:
            break
        line, node = found[0].start_mark.line + 1, found[1]
    return line
