"""Result documents as strict JSON: a figure that is not a number (NaN, ±inf: nothing measured, e.g. the
neighbour-state age of a helicopter that follows no one) is written ``null``.

Python's ``json`` writes ``NaN`` and ``Infinity`` by default, which JavaScript's ``JSON.parse``, jq's
strict mode and most other parsers refuse. Written this way: ``summary.json``, ``agent-<N>.json``, the
agents' Zenoh status documents, ``heliform sim --json``, ``fleet bench --json``, ``sweep --json`` and
``gcs status --json``; :func:`num` reads a figure back.
"""

from __future__ import annotations

import json
import math
from typing import Any


def finite_or_none(obj: Any) -> Any:
    """``obj`` with every non-finite float (also inside dicts, lists and tuples) replaced by None."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_none(v) for v in obj]
    return obj


def num(v: Any) -> float:
    """A figure read back from such a document: ``null`` (None) is NaN again, anything else a float."""
    return math.nan if v is None else float(v)


def dumps(doc: Any, **kwargs: Any) -> str:
    """:func:`json.dumps` of :func:`finite_or_none` of ``doc``, refusing any non-finite number left
    (``allow_nan=False``); ``kwargs`` as json.dumps's (``indent``, ``default``, ...)."""
    return json.dumps(finite_or_none(doc), allow_nan=False, **kwargs)
