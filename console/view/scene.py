"""The look of the console's 3D scene: dark theme, explicit lights, Z up, a floor grid."""

from __future__ import annotations

import viser

# White guidance (the assistance wireframe) vanishes on viser's light theme,
# so the console is dark (SPEC 6). The environment map costs seconds per
# frame in software rendering; plain lights show the same shapes.
GRID_SIZE_M = 12.0


def configure_scene(server: viser.ViserServer) -> None:
    server.gui.configure_theme(dark_mode=True, show_share_button=False)
    server.scene.set_up_direction("+z")
    server.scene.configure_environment_map(None)
    server.scene.configure_default_lights(enabled=False)
    server.scene.add_light_hemisphere(
        "/lights/sky", sky_color=(235, 240, 255), ground_color=(60, 60, 70), intensity=1.6
    )
    server.scene.add_light_directional("/lights/sun", intensity=2.2, position=(4.0, -3.0, 8.0))
    server.scene.add_light_directional("/lights/fill", intensity=0.8, position=(-4.0, 5.0, 3.0))
    server.scene.add_grid(
        "/floor",
        width=GRID_SIZE_M,
        height=GRID_SIZE_M,
        cell_size=0.5,
        section_size=1.0,
        cell_color=(70, 72, 80),
        section_color=(115, 118, 128),  # grey: white is for guidance
        plane="xy",
        position=(GRID_SIZE_M / 4, 0.0, 0.0),
    )
