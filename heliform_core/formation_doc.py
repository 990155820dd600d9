"""A small formation description (a JSON/YAML mapping) turned into a :class:`~heliform_core.mesh.Formation`.

Layout::

    {"name": "vee", "min_separation_m": 2.5,            # min_separation_m optional
     "slots": [
       {"helicopter": "1", "scheme": "leader", "dx": 0, "dy": 0, "dz": 0, "psi": 0},   # offsets optional
       {"helicopter": "2", "scheme": "l-alpha", "leaders": ["1"], "l": 5, "alpha": 1.5708, "z": 0, "psi": 0},
       {"helicopter": "3", "scheme": "l-l", "leaders": ["2", "1"], "l1": 5, "l2": 7.07, "beta": 1.5708,
        "psi": 0}]}

Lengths in m, angles in rad, z down (a negative z puts the follower above its leader). ``z`` and
``psi`` default to 0. Unknown keys are rejected, and every error names the key it is about
(``slots[2].l1``). This module only checks the document's form; :func:`heliform_core.mesh.validate`
checks the mesh rules.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from .mesh import DEFAULT_MIN_SEPARATION_M, SCHEMES, Formation, Slot


class FormationDocError(ValueError):
    """The description is malformed. ``key`` is the dotted path of the offending entry."""

    def __init__(self, key: str, message: str) -> None:
        self.key = key
        super().__init__(f"{key}: {message}")


#: scheme -> (required parameter keys, optional keys with defaults), in Slot.params order.
PARAM_KEYS: dict[str, tuple[tuple[str, ...], dict[str, float]]] = {
    "leader": ((), {"dx": 0.0, "dy": 0.0, "dz": 0.0, "psi": 0.0}),
    "l-alpha": (("l", "alpha"), {"z": 0.0, "psi": 0.0}),
    "l-l": (("l1", "l2", "beta"), {"psi": 0.0}),
}
PARAM_ORDER = {
    "leader": ("dx", "dy", "dz", "psi"),
    "l-alpha": ("l", "alpha", "z", "psi"),
    "l-l": ("l1", "l2", "beta", "psi"),
}
TOP_KEYS = {"name", "slots", "min_separation_m"}


def _number(key: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise FormationDocError(key, f"must be a number, got {type(v).__name__} {v!r}")
    f = float(v)
    if not math.isfinite(f):
        raise FormationDocError(key, f"must be finite, got {v!r}")
    return f


def _slot(key: str, d: Any) -> Slot:
    if not isinstance(d, Mapping):
        raise FormationDocError(key, f"must be a mapping, got {type(d).__name__}")
    for req in ("helicopter", "scheme"):
        if req not in d:
            raise FormationDocError(f"{key}.{req}", "missing")
    hid = d["helicopter"]
    if isinstance(hid, bool) or not isinstance(hid, str | int):
        raise FormationDocError(f"{key}.helicopter", f"must be a string, got {hid!r}")
    hid = str(hid)
    scheme = d["scheme"]
    if scheme not in SCHEMES:
        raise FormationDocError(
            f"{key}.scheme", f"unknown scheme {scheme!r} (use one of {', '.join(SCHEMES)})"
        )
    required, optional = PARAM_KEYS[scheme]
    allowed = {"helicopter", "scheme", *required, *optional}
    if scheme != "leader":
        allowed.add("leaders")
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise FormationDocError(
            f"{key}.{unknown[0]}", f"unknown key for scheme {scheme} (allowed: {', '.join(sorted(allowed))})"
        )
    leaders: tuple[str, ...] = ()
    if scheme != "leader":
        if "leaders" not in d:
            raise FormationDocError(f"{key}.leaders", "missing")
        raw = d["leaders"]
        ok = isinstance(raw, list) and all(isinstance(x, str | int) and not isinstance(x, bool) for x in raw)
        if not ok:
            raise FormationDocError(f"{key}.leaders", f"must be a list of helicopter ids, got {raw!r}")
        leaders = tuple(str(x) for x in raw)
    vals: dict[str, float] = dict(optional)
    for r in required:
        if r not in d:
            raise FormationDocError(f"{key}.{r}", f"missing (scheme {scheme} needs {', '.join(required)})")
    for k in (*required, *optional):
        if k in d:
            vals[k] = _number(f"{key}.{k}", d[k])
    params = tuple(vals[k] for k in PARAM_ORDER[scheme])
    return Slot(hid, scheme, leaders, params)  # type: ignore[arg-type]


def formation_from_doc(doc: Any) -> Formation:
    """Build a Formation from a parsed description. Raises :class:`FormationDocError`."""
    if not isinstance(doc, Mapping):
        raise FormationDocError("<document>", f"must be a mapping, got {type(doc).__name__}")
    unknown = sorted(set(doc) - TOP_KEYS)
    if unknown:
        raise FormationDocError(unknown[0], f"unknown key (allowed: {', '.join(sorted(TOP_KEYS))})")
    if "name" not in doc:
        raise FormationDocError("name", "missing")
    if not isinstance(doc["name"], str) or not doc["name"]:
        raise FormationDocError("name", f"must be a non-empty string, got {doc['name']!r}")
    if "slots" not in doc:
        raise FormationDocError("slots", "missing")
    slots = doc["slots"]
    if not isinstance(slots, list) or not slots:
        raise FormationDocError("slots", "must be a non-empty list of slots")
    sep = DEFAULT_MIN_SEPARATION_M
    if "min_separation_m" in doc:
        sep = _number("min_separation_m", doc["min_separation_m"])
        if sep < 0:
            raise FormationDocError("min_separation_m", f"must be >= 0, got {sep:g}")
    return Formation(doc["name"], tuple(_slot(f"slots[{i}]", s) for i, s in enumerate(slots)), sep)


def formation_to_doc(formation: Formation) -> dict[str, Any]:
    """The description of a Formation (inverse of :func:`formation_from_doc`)."""
    slots = []
    for s in formation.slots:
        d: dict[str, Any] = {"helicopter": s.helicopter, "scheme": s.scheme}
        if s.leaders:
            d["leaders"] = list(s.leaders)
        for k, v in zip(PARAM_ORDER[s.scheme], s.params, strict=True):
            d[k] = float(v)
        slots.append(d)
    return {"name": formation.name, "min_separation_m": formation.min_separation_m, "slots": slots}
