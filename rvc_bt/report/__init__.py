"""Reports of recorded trials: per-trial Fig. 3-style figures, detector scores, side-by-side statistics."""

from rvc_bt.report.build import build_report

__all__ = ["build_report"]
