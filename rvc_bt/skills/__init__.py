"""Built-in skills: one per file, each a py_trees behaviour driving the MPC (registered as entry points)."""
