"""The web console (`rvc-bt console`): a page on localhost with the live microscope feed and overlays,
click-to-goal on `rvc/ui/goal`, the live tree, detector score plots, abort and e-stop.

`state` holds what the console knows, `bridge` is its Zenoh side, `http_server` its HTTP side, `app` ties
them together; `static/` is the page (plain HTML/JS/CSS, nothing fetched from elsewhere). docs/console.md.
"""

from rvc_bt.console.app import Console
from rvc_bt.console.state import ConsoleState

__all__ = ["Console", "ConsoleState"]
