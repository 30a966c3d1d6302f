"""Replaying recorded trials: the tree at any time (`tree_at`) and republishing over Zenoh (`republish`)."""
