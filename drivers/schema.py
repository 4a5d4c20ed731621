"""The schema layer's common part: strict declared models (pydantic v2) and their errors as
one line naming the dotted key.

Every file the bench reads (scene, rig, Modbus profile, calibration file) and every driver's
``params`` table is a model derived from :class:`Strict`: unknown keys refused (with a
did-you-mean), no type coercion (``true`` is not 1, ``"3"`` is not 3, an integer key refuses
1.5), NaN and infinity refused, denormal numbers refused. Numbers carry their bounds as
:func:`number` / :func:`integer` annotations, which also write them into the JSON Schema
(``bench schema``). Checks between keys raise :func:`fail` naming the key they blame.

:func:`describe` turns the first error of a :class:`pydantic.ValidationError` into
``(dotted key, message)`` in the wording the bench has always used ("must be in [0, 0.5),
got 0.9", "unknown key; did you mean 'overlap'?", "required key is missing"); callers add
the file and raise their own error type (``InputError`` in bench, ``ConfigurationError``
here). This module imports nothing of bench: drivers may use it.
"""
from __future__ import annotations

import difflib
import sys
import types
import typing
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Literal, Union

from pydantic import BaseModel, ConfigDict, Discriminator, Tag, ValidationError
from pydantic_core import PydanticCustomError, core_schema

__all__ = ["Strict", "Bounds", "Expect", "TagKey", "number", "integer", "tagged", "fail",
           "describe", "ValidationError", "show", "one_line"]


class Strict(BaseModel):
    """Base of every declared model: strict types, no unknown keys, immutable."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False,
                              hide_input_in_errors=False)
    # how an unknown key is called in messages (a rig's [faults] table: "unknown fault kind")
    unknown_label: ClassVar[str] = "unknown key"
    known_label: ClassVar[str] = "known keys"


def fail(key: str | None, message: str) -> PydanticCustomError:
    """The error of a check between keys (raise it from a validator): ``key`` is the key of
    the model being validated that the message blames (None: the model's own table)."""
    return PydanticCustomError("check", "{message}", {"message": message, "key": key})


def _fmt(x: float) -> str:
    return f"{x:g}"


@dataclass(frozen=True)
class Bounds:
    """A number's range (closed unless ``lo_open``/``hi_open``), checked after the type, with
    denormal floats refused; written into the JSON Schema as minimum/maximum."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def __get_pydantic_core_schema__(self, source, handler):
        return core_schema.no_info_after_validator_function(self.check, handler(source))

    def __get_pydantic_json_schema__(self, cs, handler):
        js = handler(cs)
        if self.lo is not None:
            js["exclusiveMinimum" if self.lo_open else "minimum"] = self.lo
        if self.hi is not None:
            js["exclusiveMaximum" if self.hi_open else "maximum"] = self.hi
        return js

    def check(self, v):
        if isinstance(v, float) and v != 0.0 and abs(v) < sys.float_info.min:
            raise fail(None, f"must not be a denormal number (0 < |x| < "
                             f"{sys.float_info.min:.3g}), got {v!r}")
        lo, hi = self.lo, self.hi
        if (lo is not None and (v <= lo if self.lo_open else v < lo)) or \
                (hi is not None and (v >= hi if self.hi_open else v > hi)):
            raise fail(None, f"must be {self.text()}, got {_fmt(v)}")
        return v

    def text(self) -> str:
        """The range as the messages say it: ``in [0, 0.5)``, ``>= 1``, ``< 60``."""
        lo, hi = self.lo, self.hi
        if lo is not None and hi is not None:
            return (f"in {'(' if self.lo_open else '['}{_fmt(lo)}, {_fmt(hi)}"
                    f"{')' if self.hi_open else ']'}")
        if lo is not None:
            return f"{'>' if self.lo_open else '>='} {_fmt(lo)}"
        return f"{'<' if self.hi_open else '<='} {_fmt(hi)}"


def number(lo=None, hi=None, *, lo_open=False, hi_open=False):
    """A finite float (an integer is taken as a float) within the bounds."""
    return Annotated[float, Bounds(lo, hi, lo_open, hi_open)]


def integer(lo=None, hi=None):
    """An integer (1.5, true and "3" refused) within [lo, hi]."""
    return Annotated[int, Bounds(lo, hi)]


@dataclass(frozen=True)
class Expect:
    """What an array key holds, as messages say it ("an array of two numbers"); ``index``
    False names the key alone for an error in one of its items (a pair, a vector)."""

    what: str
    index: bool = True


@dataclass(frozen=True)
class TagKey:
    """Marks a union told apart by the string at ``key`` (its tag); ``choices`` in messages."""

    key: str
    choices: tuple


_BAD_TAG = "\0not a string"


def tagged(key: str, members: dict, default: str | None = None, *, tag_of=None):
    """A union of models told apart by ``key`` (``default`` when absent), as pydantic's
    callable discriminator; ``tag_of(dict) -> str | None`` overrides how the tag is found.
    Several tags may name one model (the JSON Schema then lists it once)."""
    canonical: dict[str, str] = {}
    models: dict[str, type] = {}
    for t, m in members.items():
        first = next((c for c, cm in models.items() if cm is m), None)
        canonical[t] = first or t
        if first is None:
            models[t] = m

    def discriminate(v):
        if isinstance(v, BaseModel):
            return canonical.get(getattr(v, key, None))
        if not isinstance(v, dict):
            return None
        t = tag_of(v) if tag_of is not None else v.get(key, default)
        if t is None:
            return None
        return canonical.get(t, t) if isinstance(t, str) else _BAD_TAG

    union = Union[tuple(Annotated[m, Tag(t)] for t, m in models.items())]  # noqa: UP007
    choices = tuple(t for t in members if not t.startswith("<"))
    return Annotated[union, Discriminator(discriminate), TagKey(key, choices)]


# --------------------------------------------------------------------------- messages

def show(v) -> str:
    """A value from a file as messages quote it."""
    if isinstance(v, str):
        return f'"{v}" (a string)'
    if isinstance(v, bool):
        return f"{str(v).lower()} (a boolean)"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, int) and abs(v) >= 10 ** 20:
        return f"an integer of {len(str(abs(v)))} digits"
    return repr(v)


def one_line(text: str) -> str:
    """``text`` with line breaks and other unprintable characters backslash-escaped."""
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii")
                   for c in text)


def _is_model(tp) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _unwrap(tp, meta: list):
    """``tp`` without Annotated (its metadata appended to ``meta``) and without Optional."""
    while True:
        if typing.get_origin(tp) is Annotated:
            args = typing.get_args(tp)
            tp, meta = args[0], meta + list(args[1:])
            continue
        if typing.get_origin(tp) in (Union, types.UnionType):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            if len(args) == 1:
                tp = args[0]
                continue
        return tp, meta


def _tag_of(member) -> str | None:
    if typing.get_origin(member) is Annotated:
        for m in typing.get_args(member)[1:]:
            if isinstance(m, Tag):
                return m.tag
    return None


def _names(model) -> set:
    return {f.alias or n for n, f in model.model_fields.items()}


def _walk(root, loc):
    """(dotted key parts, type at ``loc``, its metadata, the model holding the last key)."""
    parts: list[str] = []
    node, meta, parent = root, [], None
    for el in loc:
        node, meta = _unwrap(node, meta)
        if _is_model(node) and isinstance(el, str) and el not in _names(node) and \
                any(isinstance(m, Tag) and m.tag == el for m in meta):
            meta = []  # the tag of a union of one member
        elif _is_model(node) and isinstance(el, str):
            parent = node
            field = next((f for n, f in node.model_fields.items() if (f.alias or n) == el), None)
            parts.append(el)
            if field is None:
                node, meta = Any, []
                continue
            node, meta = field.annotation, list(field.metadata)
        elif typing.get_origin(node) in (Union, types.UnionType):
            member = next((m for m in typing.get_args(node) if _tag_of(m) == el), None)
            if member is None and isinstance(el, str):  # a plain union: pydantic names the
                continue                                # member tried (str, int): keep all
            node, meta = (member, []) if member is not None else (Any, [])
        elif typing.get_origin(node) in (list, tuple) and isinstance(el, int):
            if not any(isinstance(m, Expect) and not m.index for m in meta):
                if parts:
                    parts[-1] += f"[{el}]"
                else:
                    parts.append(f"[{el}]")
            args = typing.get_args(node)
            node, meta = (args[0] if args else Any), []
        elif typing.get_origin(node) is dict:
            parts.append(str(el))
            args = typing.get_args(node)
            node, meta = (args[1] if len(args) == 2 else Any), []
        else:
            parts.append(str(el))
            node, meta = Any, []
    node, meta = _unwrap(node, meta)
    return parts, node, meta, parent


def _expected(node, meta) -> str:
    for m in meta:
        if isinstance(m, Expect):
            return m.what
    if node is bool:
        return "true or false"
    if node is int:
        return "an integer"
    if node is float:
        return "a number"
    if node is str:
        return "a string"
    if _is_model(node) or typing.get_origin(node) is dict or node is dict:
        return "a table"
    if typing.get_origin(node) in (list, tuple):
        return "an array"
    if typing.get_origin(node) in (Union, types.UnionType):
        alts = [_expected(*_unwrap(a, [])) for a in typing.get_args(node) if a is not type(None)]
        return ", ".join(alts[:-1]) + " or " + alts[-1] if len(alts) > 1 else alts[0]
    return "a valid value"


def choice_message(v, choices) -> str:
    """``must be one of 'a', 'b', got 'x'; did you mean 'a'?`` (strings quoted, as today)."""
    if all(isinstance(c, str) for c in choices):
        if not isinstance(v, str):
            return f"must be a string, got {show(v)}"
        hint = difflib.get_close_matches(v, choices, n=1)
        extra = f"; did you mean '{hint[0]}'?" if hint else ""
        return f"must be one of {', '.join(repr(c) for c in choices)}, got '{v}'{extra}"
    return f"must be one of {', '.join(repr(c) for c in choices)}, got {show(v)}"


def unknown_key_message(key: str, model) -> str:
    """``unknown key; did you mean 'x'?`` (or the known keys when none is close)."""
    known = sorted((f.alias or n) for n, f in model.model_fields.items()) if model else []
    label = getattr(model, "unknown_label", "unknown key")
    hint = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    if hint:
        return f"{label}; did you mean '{hint[0]}'?"
    return f"{label}; {getattr(model, 'known_label', 'known keys')}: {', '.join(known)}"


def describe_error(err: dict, root) -> tuple[str, str]:
    """(dotted key, one-line message) of one pydantic error dict, for the model ``root``."""
    parts, node, meta, parent = _walk(root, err["loc"])
    kind, v, ctx = err["type"], err.get("input"), err.get("ctx") or {}
    tag = next((m for m in meta if isinstance(m, TagKey)), None)
    if kind == "check":
        if ctx.get("key"):
            parts.append(ctx["key"])
        msg = str(ctx.get("message", err["msg"]))
    elif kind == "missing":
        msg = "required key is missing"
    elif kind == "extra_forbidden":
        msg = unknown_key_message(parts[-1] if parts else "", parent)
    elif kind in ("union_tag_not_found", "union_tag_invalid") and not isinstance(v, dict):
        msg = f"must be a table, got {show(v)}"
    elif kind in ("union_tag_not_found", "union_tag_invalid") and tag is not None:
        parts.append(tag.key)
        if kind == "union_tag_not_found" or not isinstance(v, dict) or tag.key not in v:
            msg = "required key is missing"
        else:
            msg = choice_message(v[tag.key], tag.choices)
    elif kind == "literal_error":
        msg = choice_message(v, typing.get_args(node) if typing.get_origin(node) is Literal
                             else tuple(ctx.get("expected", "").split(", ")))
    elif kind == "finite_number":
        msg = f"must be a finite number, got {v!r}"
    elif kind in ("float_type", "int_type", "string_type", "bool_type", "list_type",
                  "tuple_type", "dict_type", "model_type", "model_attributes_type",
                  "too_short", "too_long", "int_from_float", "float_parsing", "int_parsing"):
        msg = f"must be {_expected(node, meta)}, got {show(v)}"
    else:
        msg = str(err["msg"])
    return one_line(".".join(parts)), one_line(msg)


def describe(exc: ValidationError, root) -> tuple[str, str]:
    """(dotted key, one-line message) of the first error of ``exc`` (validating ``root``) in
    the model's declared order; but an unknown key that is the near-miss of a missing key
    beside it (``ns_dg`` for ``ns_deg``) comes first: the did-you-mean says what is wrong."""
    errors = exc.errors(include_url=False)
    missing = {tuple(e["loc"]) for e in errors if e["type"] == "missing"}
    for e in errors:
        if e["type"] == "extra_forbidden" and e["loc"] and isinstance(e["loc"][-1], str):
            near = [m[-1] for m in missing if m[:-1] == tuple(e["loc"][:-1])
                    and isinstance(m[-1], str)]
            if difflib.get_close_matches(e["loc"][-1], near, n=1, cutoff=0.8):
                return describe_error(e, root)
    return describe_error(errors[0], root)
