"""The pure planning core: numpy only, no I/O, no threads, no viser (SPEC 4)."""
