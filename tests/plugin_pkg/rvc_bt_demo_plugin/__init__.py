"""A tiny third-party rvc-bt plug-in package (test fixture): a counting skill and a tick-budget condition."""
