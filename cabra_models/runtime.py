"""Torch's process-wide settings, changed only inside a ``with`` block and restored after it.

Training and benchmarks want one thread per process, flushed denormals (the student) and a seeded
parameter initialisation; none of that may leak into the caller's session. Library code changes
these settings only through the two context managers here.

Example
-------
>>> import torch
>>> before = torch.get_num_threads()
>>> with torch_settings(threads=1):
...     torch.get_num_threads()
1
>>> torch.get_num_threads() == before
True
>>> with seeded(0):
...     a = torch.rand(2)
>>> with seeded(0):
...     b = torch.rand(2)
>>> bool((a == b).all())
True
"""
from __future__ import annotations

import dataclasses
import math
import types
import typing
from contextlib import contextmanager
from typing import Any, Iterator

import torch

__all__ = ["check_fields", "rng_preserved", "seeded", "torch_settings"]


def _denormals_flushed() -> bool:
    """Whether denormal floats are flushed to zero now (torch offers a setter only)."""
    tiny = torch.tensor([1e-40], dtype=torch.float32)  # a float32 denormal
    return bool((tiny * 1.0 == 0).item())


@contextmanager
def torch_settings(*, threads: int | None = None, flush_denormal: bool | None = None) -> Iterator[None]:
    """Within the block, torch uses ``threads`` intra-op threads and flushes denormals or not
    (``None`` leaves a setting as it is); both are restored on exit, also after an error."""
    if threads is not None and threads < 1:
        raise ValueError(f"threads must be at least 1, got {threads}")
    old_threads, old_flush = torch.get_num_threads(), _denormals_flushed()
    try:
        if threads is not None:
            torch.set_num_threads(threads)
        if flush_denormal is not None:
            torch.set_flush_denormal(flush_denormal)
        yield
    finally:
        torch.set_num_threads(old_threads)
        torch.set_flush_denormal(old_flush)


@contextmanager
def seeded(seed: int) -> Iterator[None]:
    """Run the block on torch's global generator seeded with ``seed`` (e.g. for ``nn.Module``
    initialisation, which draws from it), and restore the caller's generator state afterwards."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


@contextmanager
def rng_preserved() -> Iterator[None]:
    """Run the block (e.g. building a module whose weights are then loaded) without moving the
    caller's global torch generator: its state is restored afterwards."""
    with torch.random.fork_rng(devices=[]):
        yield


def check_fields(config: Any, positive: tuple[str, ...] = ()) -> None:
    """Refuse a config dataclass whose fields do not hold what their annotations say.

    Every field's value is checked against its annotation (``int``, ``float`` (an int is a float),
    ``bool``, ``str``, ``X | None``, ``tuple[...]`` (a list is accepted, as JSON stores one),
    ``dict[str, float]``); every number must be finite and non-negative (the configs hold sizes, rates,
    weights, temperatures and seeds), and the fields named in ``positive`` strictly positive. The
    messages name the class and the field, so a hand-edited ``config.json`` (``"256"``, ``"False"``,
    ``null``, a negative temperature) fails on the field it broke.

    Example
    -------
    >>> from dataclasses import dataclass
    >>> @dataclass
    ... class C:
    ...     n: int = 3
    ...     tau: float = 0.1
    >>> check_fields(C(n="256"))
    Traceback (most recent call last):
    ...
    TypeError: C.n: expected int, got '256' (str)
    >>> check_fields(C(tau=-0.1), positive=("tau",))
    Traceback (most recent call last):
    ...
    ValueError: C.tau: expected a number > 0, got -0.1
    """
    hints = typing.get_type_hints(type(config))
    for f in dataclasses.fields(config):
        value, want = getattr(config, f.name), hints.get(f.name)
        where = f"{type(config).__name__}.{f.name}"
        if want is not None and not _holds(value, want):
            raise TypeError(f"{where}: expected {_type_name(want)}, got {value!r} ({type(value).__name__})")
        for x in (value.values() if isinstance(value, dict) else value if isinstance(value, (list, tuple))
                  else (value,)):
            if isinstance(x, (int, float)) and not isinstance(x, bool):
                if not math.isfinite(x) or x < 0 or (f.name in positive and x <= 0):
                    raise ValueError(f"{where}: expected a number {'> 0' if f.name in positive else '>= 0'}, "
                                     f"got {x!r}")


def _holds(value: Any, want: Any) -> bool:
    origin, args = typing.get_origin(want), typing.get_args(want)
    if origin in (typing.Union, types.UnionType):
        return any(_holds(value, a) for a in args)
    if want is type(None):
        return value is None
    if want is bool:
        return isinstance(value, bool)
    if want is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if want is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if want is str:
        return isinstance(value, str)
    if origin is tuple:
        if not isinstance(value, (tuple, list)):
            return False
        item = args[0] if len(args) == 2 and args[1] is Ellipsis else None
        if item is not None:
            return all(_holds(v, item) for v in value)
        return len(args) == len(value) and all(_holds(v, a) for v, a in zip(value, args))
    if origin is dict:
        return isinstance(value, dict) and all(_holds(k, args[0]) and _holds(v, args[1]) for k, v in value.items())
    return True  # an annotation this check does not know: left to the config's own checks


def _type_name(want: Any) -> str:
    return getattr(want, "__name__", None) if typing.get_origin(want) is None else str(want).replace("typing.", "")
