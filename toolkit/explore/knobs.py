"""A method's knobs, read from its options dataclass: the form fields the page generates.

Nothing here names a method or an option: the fields, their types and defaults come from
``dataclasses.fields`` and the type hints, the help text from the class docstrings (along the MRO,
so a subclass that documents only what it changes still gets its parent's text), and the choices
of a string option from, in order, a ``Literal`` hint, ``field(metadata={"choices": ...})``, the
quoted words of its docstring entry, or the ValueError the options class itself raises for a
value it does not know. A new option therefore shows up on the page without editing the page, and
the value a user types is checked by the method's own validation, never by a copy of it here.
"""
from __future__ import annotations

import dataclasses
import inspect
import re
import types
import typing
from dataclasses import dataclass
from typing import Any, Callable

_NONE_WORDS = ("", "none", "null")


@dataclass(frozen=True)
class Knob:
    """One form field: ``kind`` is "bool", "choice", "int", "float" or "str"."""
    name: str
    kind: str
    default: Any
    optional: bool = False
    choices: tuple = ()
    doc: str = ""

    def text(self, value) -> str:
        """The value as the form shows it (``None`` as "None")."""
        return "None" if value is None else str(value)

    def parse(self, raw):
        """The form's value as the option's type; a ValueError naming the knob when it is not one."""
        if isinstance(raw, str):
            raw = raw.strip()
        if raw is None or (isinstance(raw, str) and raw.lower() in _NONE_WORDS):
            if self.optional:
                return None
            raise ValueError(f"{self.name} needs a value (it cannot be None)")
        try:
            if self.kind == "bool":
                if isinstance(raw, bool):
                    return raw
                if str(raw).lower() in ("true", "1", "yes", "on"):
                    return True
                if str(raw).lower() in ("false", "0", "no", "off"):
                    return False
                raise ValueError
            if self.kind == "int":
                f = float(raw)
                if f != int(f):
                    raise ValueError
                return int(f)
            if self.kind == "float":
                return float(raw)
        except (TypeError, ValueError):
            raise ValueError(f"{self.name} must be {'an' if self.kind == 'int' else 'a'} "
                             f"{ {'int': 'integer', 'float': 'number', 'bool': 'true/false'}[self.kind]}"
                             f"{' or None' if self.optional else ''}, got {raw!r}") from None
        if self.kind == "choice" and self.choices and raw not in self.choices:
            shown = ", ".join(map(str, self.choices))
            raise ValueError(f"{self.name} must be one of {shown}; got {raw!r}")
        return str(raw)


def _unwrap(hint) -> tuple[Any, bool]:
    """``(inner type, optional)`` of ``X | None`` / ``Optional[X]``."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        optional = len(args) < len(typing.get_args(hint))
        return (args[0] if len(args) == 1 else str), optional
    return hint, False


def doc_entries(cls, names) -> dict[str, str]:
    """``name -> text`` of the ``name: text`` entries for ``names`` in the docstrings of ``cls`` and
    its bases (subclass entries win).

    An entry is one or more comma-separated field names and a colon, at a line start or after a
    sentence; it runs until the next entry or a blank line.
    """
    names = set(names)
    out: dict[str, str] = {}
    head = re.compile(r"(?:(?<=\n)|(?<=^)|(?<=\. ))\s*([A-Za-z_]\w*(?:\s*,\s*[A-Za-z_]\w*)*):\s")
    for klass in reversed(inspect.getmro(cls)):
        doc = inspect.cleandoc(klass.__doc__) if klass.__doc__ else ""
        for para in re.split(r"\n\s*\n", doc):
            hits = [m for m in head.finditer(para)
                    if all(n.strip() in names for n in m.group(1).split(","))]
            for m, nxt in zip(hits, hits[1:] + [None]):
                text = " ".join(para[m.end(): nxt.start() if nxt else len(para)].split())
                for n in m.group(1).split(","):
                    out[n.strip()] = text
    return out


def _quoted_words(text: str) -> tuple[str, ...]:
    seen: list[str] = []
    for w in re.findall(r"[\"']([A-Za-z_][\w\-]*)[\"']", text):
        if w not in seen:
            seen.append(w)
    return tuple(seen)


def _probe_choices(cls, name: str, check: Callable | None) -> tuple[str, ...]:
    """The choices a ValueError of the options class (or ``check``) lists for an unknown value."""
    try:
        opts = cls(**{name: "\x00unknown"})
        if check is not None:
            check(opts)
    except ValueError as exc:
        text = str(exc)
        m = re.search(r"one of ([^;]+?)(?:;|$)", text)
        if m:
            words = [w.strip(" '\"") for w in m.group(1).split(",")]
        else:  # "must be 'a' or 'b'"
            words = re.findall(r"'([A-Za-z_][\w\-]*)'", text.split(";")[0])
            if not re.search(r"must be '[^']+'(?:, '[^']+')* or '[^']+'", text):
                words = []
        return tuple(w for w in words if re.fullmatch(r"[A-Za-z_][\w\-]*", w) and w != "None")
    except Exception:  # noqa: BLE001 - a check that fails otherwise just gives no choices
        pass
    return ()


def knobs(options_cls, *, check: Callable | None = None) -> list[Knob]:
    """The form fields of an options dataclass, in declaration order.

    ``check(options)`` is the method's own validation (e.g. ``supports`` bound to a scene) used to
    read the choices of a string option that neither its hint nor its docstring lists.
    """
    hints = typing.get_type_hints(options_cls)
    docs = doc_entries(options_cls, [f.name for f in dataclasses.fields(options_cls)])
    out = []
    for f in dataclasses.fields(options_cls):
        if not f.init:
            continue
        hint, optional = _unwrap(hints.get(f.name, str))
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        doc = docs.get(f.name, "")
        choices: tuple = ()
        if typing.get_origin(hint) is typing.Literal:
            choices = tuple(a for a in typing.get_args(hint) if a is not None)
            kind = "choice"
        elif hint is bool:
            kind = "bool"
        elif hint is int:
            kind = "int"
        elif hint is float:
            kind = "float"
        else:
            choices = tuple(f.metadata.get("choices", ())) or \
                _probe_choices(options_cls, f.name, check) or _quoted_words(doc)
            kind = "choice" if choices else "str"
        if optional and kind == "choice" and None not in choices:
            choices = (None, *choices)
        if kind == "choice" and default not in choices:
            choices = (*choices, default)
        out.append(Knob(f.name, kind, default, optional, choices, doc))
    return out


def signature_knobs(fn, *, skip: tuple[str, ...] = ()) -> list[Knob]:
    """Form fields of a function's keyword parameters with defaults (e.g. the VTK peer's)."""
    docs_text = inspect.getdoc(fn) or ""
    hints = typing.get_type_hints(fn)
    out = []
    for p in inspect.signature(fn).parameters.values():
        if p.name in skip or p.default is inspect.Parameter.empty:
            continue
        hint, optional = _unwrap(hints.get(p.name, str))
        m = re.search(rf"^\s*{p.name}:\s*(.*(?:\n\s{{8,}}.*)*)", docs_text, re.M)
        doc = " ".join(m.group(1).split()) if m else ""
        kind = {bool: "bool", int: "int", float: "float"}.get(hint, "str")
        choices: tuple = ()
        if kind == "str":
            choices = _quoted_words(doc)
            kind = "choice" if choices else "str"
            if kind == "choice" and p.default not in choices:
                choices = (*choices, p.default)
        out.append(Knob(p.name, kind, p.default, optional, choices, doc))
    return out


def parse_all(knob_list: list[Knob], raw: dict) -> tuple[dict, dict]:
    """``(values, errors)``: the parsed values that differ from the defaults, and per-knob messages."""
    values, errors = {}, {}
    for k in knob_list:
        if k.name not in raw:
            continue
        try:
            v = k.parse(raw[k.name])
        except ValueError as exc:
            errors[k.name] = str(exc)
            continue
        if v != k.default:
            values[k.name] = v
    return values, errors


def blame(knob_list: list[Knob], message: str) -> str | None:
    """The knob a validation message is about (the first knob name it mentions as a word)."""
    for k in knob_list:
        if re.search(rf"(?<![\w]){re.escape(k.name)}(?![\w])", message):
            return k.name
    return None
