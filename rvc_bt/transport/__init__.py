"""Transport: the wire codec (docs/wire.md), key expressions, and the one place Zenoh sessions are opened.

Import from the submodules: `keys.Keys`, `session.open_session`, `codec.encode/decode`, `bus.TypedSubscriber`.
"""
