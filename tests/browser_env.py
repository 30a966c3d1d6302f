"""Where the console's browser tests find Chromium and playwright-core, and why they skip without them
(`make browser-deps` installs both; never a browser download)."""

from __future__ import annotations

import shutil
from pathlib import Path

BROWSER_DIR = Path(__file__).resolve().parent / "browser"
CHROMIUM = Path("/usr/bin/chromium")


def browser_missing() -> str:
    """What is missing to drive the console in a browser ("" when nothing is)."""
    if not CHROMIUM.exists():
        return f"{CHROMIUM} is absent (apt-get install -y chromium)"
    if shutil.which("node") is None:
        return "node is absent (apt-get install -y nodejs npm)"
    if not (BROWSER_DIR / "node_modules" / "playwright-core").is_dir():
        return "playwright-core is absent (npm ci --prefix tests/browser)"
    return ""
