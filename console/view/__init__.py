"""The thin view: draws snapshots into a viser scene; computes nothing of its own."""
