"""Parameter schemas of installed plug-ins as plain data: name, type, default, range, unit, description.

Used by `rvc-bt plugins`. The unit is read from the parameter name's suffix (`speed_mm_s` → mm/s).
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from rvc_bt.tree.registry import KINDS, Registry

_UNITS = {"_mm_s": "mm/s", "_um_s": "µm/s", "_m_s": "m/s", "_rad_s": "rad/s", "_deg_s": "deg/s",
          "_mm": "mm", "_um": "µm", "_m": "m", "_px": "px", "_s": "s", "_ms": "ms", "_hz": "Hz",
          "_deg": "deg", "_rad": "rad", "_n": "N", "_mn": "mN", "_pct": "%"}


def unit_of(name: str) -> str:
    """The unit spelled by a parameter name's suffix, longest match first ("" when none)."""
    for suffix in sorted(_UNITS, key=len, reverse=True):
        if name.endswith(suffix):
            return _UNITS[suffix]
    return ""


def _type_name(annotation: Any) -> str:
    text = getattr(annotation, "__name__", None)
    return text if text is not None and not str(annotation).startswith(("typing.", "list[")) else \
        str(annotation).replace("typing.", "")


def param_schema(model: type[BaseModel]) -> list[dict[str, Any]]:
    """One dict per field of `model`: name, type, required, default, min/max (with exclusivity), unit, description."""
    out = []
    for name, info in model.model_fields.items():
        row: dict[str, Any] = {"name": name, "type": _type_name(info.annotation),
                               "required": info.is_required(), "unit": unit_of(name),
                               "description": info.description or ""}
        if info.default is not PydanticUndefined:
            row["default"] = info.default
        for meta in info.metadata:
            for attr, key in (("ge", "min"), ("gt", "min_exclusive"), ("le", "max"), ("lt", "max_exclusive")):
                value = getattr(meta, attr, None)
                if value is not None:
                    row[key] = value
        out.append(row)
    return out


def describe_plugins(registry: Registry) -> dict[str, Any]:
    """Every installed skill and condition with its schema, and every entry point that failed to load."""
    data: dict[str, Any] = {}
    for kind in KINDS:
        data[f"{kind}s"] = [{"name": name, "class": registry.origin(kind, name),
                             "doc": (registry.get(kind, name).__doc__ or "").strip().splitlines()[0:1],
                             "params": param_schema(registry.get(kind, name).Params)}
                            for name in registry.names(kind)]
        for row in data[f"{kind}s"]:
            row["doc"] = row["doc"][0] if row["doc"] else ""
    data["broken"] = [{"kind": b.kind, "name": b.name, "target": b.target, "error": b.error}
                      for b in registry.broken.values()]
    return data
