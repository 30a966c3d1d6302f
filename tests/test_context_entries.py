"""Whatever a plug-in puts in `context.shared`, the entries a snapshot and a recording carry encode as JSON
(a NaN in a nested dict once made the snapshot's encode raise and end the trial)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from rvc_bt.executive.context import _jsonable
from rvc_bt.transport.codec import JsonMessage, encode


def test_nested_non_finite_numbers_become_null_and_foreign_objects_their_repr() -> None:
    shared = {"diag": {"score": math.nan, "history": [1.0, math.inf, np.float32(2.5)], 3: np.int64(7)},
              "where": Path("/tmp/x"), "flags": (True, np.bool_(False)), "grid": np.array([[1.0, np.nan]])}
    out = {k: _jsonable(v) for k, v in shared.items()}
    assert out == {"diag": {"score": None, "history": [1.0, None, 2.5], "3": 7}, "where": repr(Path("/tmp/x")),
                   "flags": [True, False], "grid": [[1.0, None]]}
    payload = encode(JsonMessage(kind="snapshot", data={"entries": out}))  # refuses NaN: must not raise
    assert b"NaN" not in payload and json.dumps(out, allow_nan=False)


def test_a_cycle_or_very_deep_nesting_ends_in_a_repr_not_a_recursion_error() -> None:
    cyclic: dict = {"name": "loop"}
    cyclic["self"] = cyclic
    out = _jsonable(cyclic)
    depth = 0
    node = out
    while isinstance(node, dict) and "self" in node:
        node, depth = node["self"], depth + 1
    assert isinstance(node, str) and depth <= 20
    json.dumps(out, allow_nan=False)
