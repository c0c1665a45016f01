"""A sweep's search space: config keys with their ranges, conditions and ties, sampled define-by-run.

``space:`` maps config keys (any key ``softac keys`` lists) to a range, drawn in the file's order:

    algo.lr_actor: {loguniform: [1.0e-4, 1.0e-3]}          # log-uniform float
    algo.tau: {uniform: [0.001, 0.02], step: 0.001}        # uniform float (step: on a grid)
    algo.learning_starts: {int: [1000, 10000], step: 1000} # integers (log: true for a log scale)
    algo.hidden_sizes: {choice: [[256, 256], [512, 512]]}  # any YAML values
    algo.lr_critic: {same_as: algo.lr_actor}               # tied to a key drawn above
    algo.alpha: {loguniform: [0.01, 0.5], when: {algo.learn_alpha: false}}   # drawn only when ...
    algo.target_entropy: {given: algo.hidden_sizes, cases: {"[256, 256]": {uniform: [-6, -2]}, ...}}

A condition (``when``, ``given``) names a key drawn above it; where it does not hold the key keeps the config's
value. Every key and every end of every range is checked against the config schema before a trial starts, so a
typo is the config's own one-line error with its "did you mean".
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass

import yaml

from softac import config as C

RANGES = ("loguniform", "uniform", "int", "choice", "same_as")
DIM_KEYS = {*RANGES, "step", "log", "when", "given", "cases"}


def text(value) -> str:
    """A value as YAML flow text, exactly: how a list-valued choice is named to Optuna and a condition matched."""
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()


def show(value) -> str:
    """A value for a table or a line: floats to 4 significant digits."""
    return f"{value:.4g}" if isinstance(value, float) else text(value)


def _forms(value) -> set[str]:
    """The texts a condition's value may stand for: ``"[256, 256]"`` as a case key names the list [256, 256]."""
    forms = {text(value)}
    if isinstance(value, str):
        try:
            forms.add(text(yaml.safe_load(value)))
        except yaml.YAMLError:
            pass
    return forms


def _scalar(value) -> bool:
    return value is None or isinstance(value, (bool, int, float, str))


@dataclass(frozen=True)
class Dim:
    """One key of the space: its range (``kind``), the condition under which it is sampled and, for ``given``,
    one range per value of the key that decides it."""

    key: str
    kind: str = ""                     # loguniform | uniform | int | choice | same_as; "" with given/cases
    low: float | int | None = None
    high: float | int | None = None
    step: float | int | None = None
    log: bool = False
    choices: tuple = ()
    source: str | None = None          # same_as
    when: tuple = ()                   # ((key, (value, ...)), ...): every one must hold
    given: str | None = None
    cases: tuple = ()                  # ((value, Dim), ...)

    def holds(self, settings: dict) -> bool:
        return all(key in settings and any(_forms(settings[key]) & _forms(v) for v in values)
                   for key, values in self.when)

    def case(self, value) -> "Dim | None":
        return next((d for text, d in self.cases if _forms(value) & _forms(text)), None)

    def suggest(self, trial, name: str):
        if self.kind == "choice":
            coded = {(c if _scalar(c) else text(c)): c for c in self.choices}
            return coded[trial.suggest_categorical(name, list(coded))]
        if self.kind == "int":
            return trial.suggest_int(name, int(self.low), int(self.high), step=int(self.step or 1), log=self.log)
        return trial.suggest_float(name, float(self.low), float(self.high), step=self.step,
                                   log=self.kind == "loguniform")

    def grid(self) -> list:
        if self.kind == "choice":
            return [c if _scalar(c) else text(c) for c in self.choices]
        if self.kind == "int":
            return list(range(int(self.low), int(self.high) + 1, int(self.step or 1)))
        n = round((self.high - self.low) / self.step)
        return [float(self.low + i * self.step) for i in range(n + 1)]


@dataclass(frozen=True)
class Space:
    dims: tuple[Dim, ...]

    @property
    def keys(self) -> list[str]:
        return [d.key for d in self.dims]

    @property
    def conditional(self) -> bool:
        return any(d.when or d.given for d in self.dims)

    def sample(self, trial) -> dict:
        """The settings of one trial, ``{config key: value}``, drawn in the file's order (Optuna define-by-run)."""
        settings: dict = {}
        for d in self.dims:
            if not d.holds(settings):
                continue
            if d.kind == "same_as":
                if d.source in settings:
                    settings[d.key] = settings[d.source]
            elif d.given is not None:
                if d.given not in settings:
                    continue
                case = d.case(settings[d.given])
                if case is not None:
                    settings[d.key] = case.suggest(trial, f"{d.key}|{d.given}={text(settings[d.given])}")
            else:
                settings[d.key] = d.suggest(trial, d.key)
        return settings

    def grid(self) -> dict:
        return {d.key: d.grid() for d in self.dims if d.kind != "same_as"}

    def encode(self, point: dict) -> dict:
        """A ``start_with`` point as Optuna's parameters (list-valued choices by their text)."""
        kinds = {d.key: d.kind for d in self.dims}
        return {k: v if kinds.get(k) != "choice" or _scalar(v) else text(v) for k, v in point.items()}


def check_value(base: dict, key: str, value, where: str) -> None:
    """``key: value`` over the trials' config, validated by the config schema (its one-line error if not)."""
    try:
        C.from_dict(C.apply_overrides(base, [(key, value)]))
    except C.ConfigError as e:
        raise C.ConfigError(f"{where}: {e}") from None


def _number(value, where: str) -> float:
    if isinstance(value, str):
        try:
            value = float(value)  # YAML 1.1 reads 1e-4 (no dot) as a string
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise C.ConfigError(f"{where}: expected a number, got {value!r}")
    return value


def _range(key: str, spec: dict, kind: str, where: str) -> Dim:
    """A loguniform / uniform / int range ``[low, high]`` (with ``step``, and ``log`` for int)."""
    bounds = spec[kind]
    if not isinstance(bounds, list) or len(bounds) != 2:
        raise C.ConfigError(f"{where}: {kind}: expected [low, high], got {bounds!r}")
    low, high = (_number(b, f"{where}: {kind}") for b in bounds)
    if kind == "int" and not all(float(b).is_integer() for b in (low, high)):
        raise C.ConfigError(f"{where}: int: expected whole numbers [low, high], got {bounds!r}")
    if low >= high:
        raise C.ConfigError(f"{where}: {kind} range [{low:g}, {high:g}] is {'empty' if low == high else 'inverted'}; "
                            f"give [low, high] with low < high (a fixed value belongs in the config, not the space)")
    if kind == "loguniform" and low <= 0:
        raise C.ConfigError(f"{where}: loguniform needs 0 < low, got [{low:g}, {high:g}] (use uniform for ranges "
                            f"that reach 0 or below)")
    step = spec.get("step")
    if step is not None:
        step = _number(step, f"{where}: step")
        if step <= 0 or kind == "loguniform" or not float((high - low) / step).is_integer() \
                or (kind == "int" and not float(step).is_integer()):
            raise C.ConfigError(f"{where}: step {step!r}: expected a positive step that divides high - low "
                                f"({high - low:g}){'; loguniform takes no step' if kind == 'loguniform' else ''}")
    log = spec.get("log", False)
    if not isinstance(log, bool) or (log and kind != "int"):
        raise C.ConfigError(f"{where}: log: true/false for int ranges (loguniform is the float one), got {log!r}")
    if kind == "int":
        return Dim(key, kind, int(low), int(high), None if step is None else int(step), log)
    return Dim(key, kind, float(low), float(high), step)


def _one_range(key: str, spec, where: str) -> Dim:
    if not isinstance(spec, dict):
        raise C.ConfigError(f"{where}: expected a range such as {{loguniform: [1.0e-4, 1.0e-3]}}, "
                            f"{{int: [1, 8]}} or {{choice: [64, 256]}}, got {spec!r}")
    for k in spec:
        if k not in DIM_KEYS:
            close = difflib.get_close_matches(str(k), sorted(DIM_KEYS), 1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise C.ConfigError(f"{where}: unknown {k!r}: {hint}valid: {', '.join(sorted(DIM_KEYS))}")
    kinds = [k for k in RANGES if k in spec]
    if len(kinds) != 1:
        raise C.ConfigError(f"{where}: give exactly one of {', '.join(RANGES)} (or given + cases), got "
                            f"{', '.join(kinds) or 'none'}")
    kind = kinds[0]
    if kind == "choice":
        choices = spec["choice"]
        if not isinstance(choices, list) or not choices:
            raise C.ConfigError(f"{where}: choice: expected a non-empty list of values, got {choices!r}")
        if len({text(c) for c in choices}) < len(choices):
            raise C.ConfigError(f"{where}: choice: the values repeat: {choices!r}")
        return Dim(key, "choice", choices=tuple(choices))
    if kind == "same_as":
        return Dim(key, "same_as", source=str(spec["same_as"]))
    return _range(key, spec, kind, where)


def _check_dim(d: Dim, base: dict, where: str) -> None:
    """Every end of the range (and every choice) builds a valid config."""
    values = d.choices if d.kind == "choice" else (d.low, d.high)
    for v in values:
        check_value(base, d.key, v, where)


def _condition_values(earlier: dict, key: str, values, where: str) -> tuple:
    """The values a ``when``/``given`` condition names, checked against the deciding key's choices."""
    if key not in earlier:
        raise C.ConfigError(f"{where}: {key!r} is not a key of the space listed above this one; a condition names "
                            f"an earlier sampled key (the config's fixed values need no condition)")
    values = tuple(values) if isinstance(values, list) else (values,)
    src = earlier[key]
    if src.kind == "choice":
        never = [v for v in values if not any(_forms(c) & _forms(v) for c in src.choices)]
        if never:
            raise C.ConfigError(f"{where}: {key} is never {text(never[0])} (its choices: "
                                f"{', '.join(text(c) for c in src.choices)})")
    return values


def parse_space(space, base: dict, where: str = "sweep.space") -> Space:
    """The ``space:`` mapping as a :class:`Space`, every key and range validated against the config schema."""
    if not isinstance(space, dict) or not space:
        raise C.ConfigError(f"{where}: expected a mapping of config keys to ranges, e.g. "
                            f"{{algo.lr_actor: {{loguniform: [1.0e-4, 1.0e-3]}}}}")
    dims: dict[str, Dim] = {}
    for key, spec in space.items():
        key = str(key)
        at = f"{where}: {key}"
        check_value(base, key, _current(base, key), where)  # an unknown key: the config's error, did you mean
        when = ()
        if isinstance(spec, dict) and "when" in spec:
            cond = spec["when"]
            if not isinstance(cond, dict) or not cond:
                raise C.ConfigError(f"{at}: when: expected {{key: value or [values]}}, got {cond!r}")
            when = tuple((str(k), _condition_values(dims, str(k), v, f"{at}: when")) for k, v in cond.items())
            spec = {k: v for k, v in spec.items() if k != "when"}
        if isinstance(spec, dict) and ("given" in spec or "cases" in spec):
            d = _given(key, spec, dims, base, at)
        else:
            d = _one_range(key, spec, at)
            if d.kind == "same_as":
                if d.source not in dims or dims[d.source].kind == "same_as":
                    raise C.ConfigError(f"{at}: same_as: {d.source!r} is not a key sampled above this one")
                _check_dim(Dim(key, **{k: getattr(dims[d.source], k) for k in ("kind", "low", "high", "choices")}),
                           base, where)
            else:
                _check_dim(d, base, where)
        dims[key] = Dim(**{**d.__dict__, "when": when})
    return Space(tuple(dims.values()))


def _current(base: dict, key: str):
    """The trials' config's own value of ``key``: a valid value, to check the key's name with."""
    node = base
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def _given(key: str, spec: dict, dims: dict, base: dict, at: str) -> Dim:
    if set(spec) - {"given", "cases"}:
        raise C.ConfigError(f"{at}: given + cases take no range of their own; put one range per case")
    if not isinstance(spec.get("cases"), dict) or not spec["cases"] or "given" not in spec:
        raise C.ConfigError(f"{at}: expected given: <an earlier key> and cases: {{value: range, ...}}")
    given = str(spec["given"])
    _condition_values(dims, given, list(spec["cases"]), f"{at}: cases")
    cases = []
    for value, sub in spec["cases"].items():
        d = _one_range(key, sub, f"{at}: cases: {text(value)}")
        if d.kind == "same_as":
            raise C.ConfigError(f"{at}: cases: {text(value)}: same_as is not a range; give it outside cases")
        _check_dim(d, base, at.rsplit(":", 1)[0])
        cases.append((value, d))
    return Dim(key, given=given, cases=tuple(cases))
