"""What every configuration dataclass shares: bounds declared once on the field, the one checker (its error names the
command-line flag), the one device resolver, and the plain-dict form of a configuration tree.

A field says what it allows in its type, once (its docstring follows it, as everywhere)::

    sigma_torque: Annotated[float, Check(gt=1e-6, le=1e9)] = 300.0

``check_fields(cfg, prefix)`` walks a config and the configs nested in it, and raises
``ValueError("--<prefix><field>: got <value>, allowed: <what the type and the Check allow>")`` for the first bad value:
one line, naming the flag as ``train_solo.py`` spells it (``--env.sigma-torque``). Rules between fields (an even
decimation at least the actuator delay, ...) are a config's ``_check_relations(prefix)``, which ``check_fields`` calls
once its fields are valid. ``FIXED`` marks a field that a built environment cannot change (it is built into the
simulation, the terrain or the recorded step): ``LocalNavEnv.set_cfg`` refuses a new value for it.

Nothing here imports Warp, Newton or Torch at module level (the learner's configs use it too).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import types
import typing
from dataclasses import dataclass
from typing import Annotated, Any, Literal

__all__ = [
    "FIXED",
    "Check",
    "bad",
    "changed_fixed_fields",
    "check_fields",
    "flag_name",
    "from_dict",
    "resolve_device",
    "to_dict",
]


@dataclass(frozen=True)
class Check:
    """Bounds of a numeric field (of each entry of a tuple field); ``ordered``: a pair (lo, hi) with lo <= hi;
    ``length``: (min, max) entries of a variable-length tuple."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    ordered: bool = False
    length: tuple[int, int] | None = None

    def holds(self, x) -> bool:
        return (
            (self.ge is None or x >= self.ge)
            and (self.gt is None or x > self.gt)
            and (self.le is None or x <= self.le)
            and (self.lt is None or x < self.lt)
        )

    def describe(self) -> str:
        """' in [0, 1)', ' > 0', ' >= 1', ... ('' without bounds)."""
        lo, lo_open = (self.gt, True) if self.gt is not None else (self.ge, False)
        hi, hi_open = (self.lt, True) if self.lt is not None else (self.le, False)
        if lo is not None and hi is not None:
            return f" in {'(' if lo_open else '['}{_num(lo)}, {_num(hi)}{')' if hi_open else ']'}"
        if lo is not None:
            return f" {'>' if lo_open else '>='} {_num(lo)}"
        if hi is not None:
            return f" {'<' if hi_open else '<='} {_num(hi)}"
        return ""


class _Fixed:
    def __repr__(self) -> str:
        return "FIXED"


FIXED = _Fixed()
"""Marks a field fixed once an environment is built: ``Annotated[int, Check(ge=1), FIXED]``."""


def _num(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def bad(flag: str, value, allowed: str) -> None:
    """Raise the one-line error of a configuration value: ``--flag: got VALUE, allowed: ALLOWED``."""
    raise ValueError(f"--{flag}: got {_show(value)!r}, allowed: {allowed}")


def _show(v):
    """A value as the user typed it (tuples as lists, as on the command line)."""
    return list(v) if isinstance(v, tuple) else v


# ---------------------------------------------------------------------------------------------------------------------
# field types


@dataclass(frozen=True)
class _Spec:
    """A field's type, unpacked: the base type, its Check, whether None is allowed and whether it is FIXED."""

    base: Any
    check: Check
    optional: bool
    fixed: bool


def _unpack(hint) -> _Spec:
    check, fixed = Check(), False
    if typing.get_origin(hint) is Annotated:
        hint, *meta = typing.get_args(hint)
        check = next((m for m in meta if isinstance(m, Check)), check)
        fixed = any(m is FIXED for m in meta)
    optional = False
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        optional = len(args) < len(typing.get_args(hint))
        hint = args[0] if len(args) == 1 else hint
    return _Spec(hint, check, optional, fixed)


@functools.cache
def _specs(cls) -> dict[str, _Spec]:
    hints = typing.get_type_hints(cls, include_extras=True)
    return {f.name: _unpack(hints[f.name]) for f in dataclasses.fields(cls)}


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def _scalar_ok(base, check: Check, v) -> bool:
    if base is bool:
        return isinstance(v, bool)
    if base is int:
        return _is_int(v) and check.holds(v)
    if base is float:
        return _is_number(v) and check.holds(v)
    if typing.get_origin(base) is Literal:
        return isinstance(v, str) and v in typing.get_args(base)
    if base is str:
        return isinstance(v, str)
    raise TypeError(f"config: no check for fields of type {base!r}")


def _scalar_allowed(base, check: Check) -> str:
    if base is bool:
        return "True or False"
    if base is int:
        return "an integer" + check.describe()
    if base is float:
        return "a number" + check.describe() if check.describe() else "a finite number"
    if typing.get_origin(base) is Literal:
        return "one of " + ", ".join(repr(c) for c in typing.get_args(base))
    return "a string"


def _value_ok(spec: _Spec, v) -> bool:
    if v is None:
        return spec.optional
    base, check = spec.base, spec.check
    if typing.get_origin(base) is tuple:
        args = typing.get_args(base)
        if not isinstance(v, (tuple, list)):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            lo, hi = check.length or (0, math.inf)
            return lo <= len(v) <= hi and all(_scalar_ok(args[0], check, x) for x in v)
        if len(v) != len(args) or not all(_scalar_ok(a, check, x) for a, x in zip(args, v, strict=True)):
            return False
        return not check.ordered or v[0] <= v[1]
    return _scalar_ok(base, check, v)


def _allowed(spec: _Spec) -> str:
    base, check = spec.base, spec.check
    if typing.get_origin(base) is tuple:
        args = typing.get_args(base)
        kind = "integers" if args[0] is int else "numbers"
        each = f", each{check.describe()}" if check.describe() else ""
        if len(args) == 2 and args[1] is Ellipsis:
            lo, hi = check.length or (0, None)
            text = f"{lo} to {hi} {kind}{each}" if hi is not None else f"at least {lo} {kind}{each}"
        elif check.ordered:
            text = f"two {kind} LO HI with LO <= HI{each}"
        else:
            text = f"{len(args)} {kind}{each}"
    else:
        text = _scalar_allowed(base, check)
    return text + (" (or None)" if spec.optional else "")


def flag_name(prefix: str, name: str) -> str:
    """The command-line spelling of a field: ``flag_name("env.", "sigma_torque") == "env.sigma-torque"``."""
    return prefix + name.replace("_", "-")


def check_fields(cfg, prefix: str = "") -> None:
    """Check every field of the dataclass ``cfg`` against its type and its ``Check``, recursing into nested configs,
    then the config's ``_check_relations(prefix)`` (rules between its fields) if it has one. ``prefix``: the flag
    prefix of ``cfg`` (``"env."``). ValueError ``--flag: got VALUE, allowed: ...`` for the first bad value."""
    for name, spec in _specs(type(cfg)).items():
        value = getattr(cfg, name)
        if dataclasses.is_dataclass(spec.base):
            if not isinstance(value, spec.base):
                bad(flag_name(prefix, name), value, f"a {spec.base.__name__}")
            check_fields(value, flag_name(prefix, name) + ".")
        elif not _value_ok(spec, value):
            bad(flag_name(prefix, name), value, _allowed(spec))
    relations = getattr(cfg, "_check_relations", None)
    if relations is not None:
        relations(prefix)


def changed_fixed_fields(old, new, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """The ``FIXED`` fields whose values differ between two configs of one class, as (flag, old, new)."""
    out = []
    for name, spec in _specs(type(old)).items():
        a, b = getattr(old, name), getattr(new, name)
        if dataclasses.is_dataclass(spec.base):
            out += changed_fixed_fields(a, b, flag_name(prefix, name) + ".")
        elif spec.fixed and _show(a) != _show(b):
            out.append((flag_name(prefix, name), a, b))
    return out


# ---------------------------------------------------------------------------------------------------------------------
# plain-dict form (YAML and checkpoints)


def to_dict(cfg) -> dict:
    """A config tree as a plain dict (YAML / checkpoint friendly: tuples become lists)."""

    def conv(x):
        if isinstance(x, dict):
            return {k: conv(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [conv(v) for v in x]
        return x

    return conv(dataclasses.asdict(cfg))


def from_dict(cls, data: dict, path: str = ""):
    """Inverse of ``to_dict``: nested configs by their field types, lists back to tuples. A key the class does not
    have is an error (a config from another version); a missing key takes the field's default."""
    if not isinstance(data, dict):
        raise ValueError(f"config: {path or cls.__name__} must be a mapping, got {type(data).__name__}")
    specs = _specs(cls)
    kwargs = {}
    for key, value in data.items():
        if key not in specs:
            raise ValueError(f"config: unknown field {path}{key} ({cls.__name__} has no field {key!r})")
        base = specs[key].base
        if dataclasses.is_dataclass(base):
            kwargs[key] = from_dict(base, value, f"{path}{key}.")
        elif isinstance(value, list):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    return cls(**kwargs)


# ---------------------------------------------------------------------------------------------------------------------
# devices


def resolve_device(device, *, flag: str = "device") -> str:
    """'cpu' or 'cuda:N' for a device name or ``torch.device`` (None: 'cuda:0' where Torch sees a GPU, else 'cpu').

    The one device resolver of the framework (training, environment, evaluation). ValueError
    ``--device: got 'tpu', allowed: ...`` for anything else, or for a CUDA device this machine does not have."""
    import torch

    if device is None:
        return "cuda:0" if torch.cuda.is_available() else "cpu"
    name = str(device)
    if name == "cpu":
        return name
    if name == "cuda":
        name = "cuda:0"
    if not (name.startswith("cuda:") and name[5:].isdigit()):
        bad(flag, device, "'cpu', 'cuda' or 'cuda:N'")
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if int(name[5:]) >= count:
        bad(flag, device, "'cpu' (no CUDA device here)" if count == 0 else f"'cpu' or 'cuda:0' .. 'cuda:{count - 1}'")
    return name
