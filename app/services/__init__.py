"""Use cases: load -> (core) -> save, one commit each."""
