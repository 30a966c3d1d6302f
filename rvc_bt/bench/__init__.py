"""Measurements behind `rvc-bt bench ...`: each module returns a JSON-ready dict of numbers."""
