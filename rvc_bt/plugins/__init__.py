"""Plug-in skills and conditions: the base classes third-party packages subclass, and their discovery."""
