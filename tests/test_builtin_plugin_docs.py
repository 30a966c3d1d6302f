"""Every built-in skill and condition says what it does in `rvc-bt plugins` (its class docstring), and every
parameter has a description: the listing is how a researcher finds the nodes a tree can use."""

from __future__ import annotations

import json
import subprocess
import sys


def test_every_builtin_node_and_parameter_is_described() -> None:
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "plugins", "--json"], capture_output=True,
                          text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    builtin = [n for kind in ("skills", "conditions") for n in data[kind] if n["class"].startswith("rvc_bt.")]
    assert len(builtin) >= 14
    undocumented = [n["name"] for n in builtin if not n["doc"].strip()]
    assert undocumented == []
    bare = [f"{n['name']}.{p['name']}" for n in builtin for p in n["params"] if not p.get("description")]
    assert bare == []
