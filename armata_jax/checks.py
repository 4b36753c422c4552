"""Argument checks shared by the public functions (one wording everywhere).

``bool`` is an ``int`` subclass but never a meaningful count, so every integer
check refuses it.
"""

from __future__ import annotations

import math
import numbers
import os
from typing import Any


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def positive_int(name: str, value: Any) -> int:
    """``value`` as an int ``>= 1``; ``ValueError`` "NAME must be a positive int" otherwise."""
    if not _is_int(value) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return int(value)


def int_at_least(name: str, value: Any, minimum: int) -> int:
    """``value`` as an int ``>= minimum``, with separate messages for a non-int and a small int."""
    if not _is_int(value):
        raise ValueError(f"{name} must be an int, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def positive_number(name: str, value: Any) -> float:
    """``value`` as a finite float ``> 0``; ``ValueError`` "NAME must be a positive finite number" otherwise."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (
        math.isfinite(value) and value > 0
    ):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


def require(module: str, extra: str, what: str) -> None:
    """``ImportError`` naming the ``pip install`` of the extra that brings
    ``module`` (for ``what``) unless it can be imported."""
    import importlib.util

    if importlib.util.find_spec(module) is None:
        raise missing(module, extra, what)


def missing(module: str, extra: str, what: str) -> ImportError:
    """The ``ImportError`` of :func:`require`, to raise from a failed import."""
    return ImportError(f'{what} needs {module}, which is not installed: pip install "armata-jax[{extra}]"')


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Whether two paths name one file (links and hard links included); for a
    path that does not exist yet, whether both resolve to the same place."""
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        norm = lambda p: os.path.normcase(os.path.realpath(p))  # noqa: E731
        return norm(a) == norm(b)
