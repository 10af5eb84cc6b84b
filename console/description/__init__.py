"""The robot description: URDF and meshes made from the config (SPEC 5, robot description)."""
