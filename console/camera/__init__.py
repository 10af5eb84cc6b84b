"""The camera adapter: intrinsics, tag detection and pose, sources, and a synthetic camera for
tests."""
