"""Config dataclasses as command-line flags: one ``--field-name`` per field, typed from its annotation,
its help text the comment beside the field in the dataclass's source, and its default."""
from __future__ import annotations

import argparse
import dataclasses
import functools
import inspect
import re
import types
import typing

__all__ = ["add_config_flags", "build_config", "config_values"]


def _bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _parser_type(parse):
    """A field's ``metadata["parse"]`` as an argparse type that shows the parser's own message."""
    def convert(text: str):
        try:
            return parse(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from err
    convert.__name__ = getattr(parse, "__name__", "value")
    return convert


def _flag_type(cls, f: dataclasses.Field):
    if "parse" in f.metadata:
        return _parser_type(f.metadata["parse"])
    hint = typing.get_type_hints(cls)[f.name]
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:  # float | None
        hint = next(a for a in typing.get_args(hint) if a is not type(None))
    if hint is bool:
        return _bool
    if hint in (int, float, str):
        return hint
    raise TypeError(f"{cls.__name__}.{f.name}: no command-line form for {hint}; give the field a "
                    f'metadata={{"parse": ...}}')


@functools.cache
def field_docs(cls) -> dict[str, str]:
    """The comment beside each field of dataclass ``cls`` (and its bases) in their source: the
    field's documentation, for ``--help``.

    >>> from cabra_models.training.loop import TrainConfig
    >>> field_docs(TrainConfig)["eval_every"]
    '0: never evaluate'
    """
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = inspect.getsource(klass)
        except (OSError, TypeError):
            continue
        for m in re.finditer(r"^\s+(\w+)\s*:[^#\n]*#\s*(.+)$", source, flags=re.M):
            docs[m.group(1)] = m.group(2).strip()
    return docs


def add_config_flags(parser: argparse.ArgumentParser, cls, prefix: str = "") -> None:
    """One ``--[prefix]field-name`` flag per field of dataclass ``cls``, typed from its annotation
    (booleans as true/false) or its ``metadata["parse"]``; unset flags stay ``None``."""
    group = parser.add_argument_group(f"{cls.__name__} ({'--' + prefix + '...' if prefix else 'flags'})")
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        group.add_argument(f"--{prefix}{f.name.replace('_', '-')}", dest=f"{prefix.replace('-', '_')}{f.name}",
                           type=_flag_type(cls, f), default=None, help=f"{field_docs(cls).get(f.name, f.name.replace('_', ' '))} (default {default})")


def config_values(cls, args: argparse.Namespace, prefix: str = "") -> dict:
    """The fields of ``cls`` whose flags were given, as {field: value}."""
    key = prefix.replace("-", "_")
    return {f.name: getattr(args, f"{key}{f.name}") for f in dataclasses.fields(cls)
            if getattr(args, f"{key}{f.name}") is not None}


def build_config(parser: argparse.ArgumentParser, cls, values: dict):
    """``cls(**values)``, a config error reported as a usage error (exit 2) naming the flag."""
    try:
        return cls(**values)
    except (TypeError, ValueError) as err:
        parser.error(str(err))
