"""The base placement map as a PNG a person can read: the paper's Figure 7, with axes and a key."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: the console has no screen
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import patheffects  # noqa: E402

from console.core.placement import PlacementMap  # noqa: E402

# The paper's colour key: dark blue at or below 40 deg, dark red at or above 90 deg.
THETA2_COLOUR_RANGE_DEG = (40.0, 90.0)


def save_region_png(
    region: PlacementMap,
    path: Path,
    *,
    attachment_name: str,
    recommended_min_theta2_rad: float,
    marked_height: tuple[float, tuple[float, float] | None] | None = None,
) -> Path:
    """Write the map to ``path``; ``marked_height`` = (Z_T, recommended interval) draws that row."""
    x, z = region.x_t_m, region.z_t_m
    step_x, step_z = x[1] - x[0], z[1] - z[0]
    extent = (x[0] - step_x / 2, x[-1] + step_x / 2, z[0] - step_z / 2, z[-1] + step_z / 2)
    fig, ax = plt.subplots(figsize=(8.0, 6.4), dpi=120, layout="constrained")
    ax.set_facecolor("#d9d9d9")
    image = ax.imshow(
        np.degrees(region.theta2_rad),
        origin="lower",
        extent=extent,
        aspect="equal",
        cmap="turbo",
        vmin=THETA2_COLOUR_RANGE_DEG[0],
        vmax=THETA2_COLOUR_RANGE_DEG[1],
        interpolation="nearest",
    )
    bar = fig.colorbar(image, ax=ax, extend="both", shrink=0.85)
    bar.set_label("θ2 for the change (deg)")
    min_deg = math.degrees(recommended_min_theta2_rad)
    # White with a dark rim, so the outline reads on dark red and on the pale legend alike.
    outline = [patheffects.withStroke(linewidth=3.5, foreground="black")]
    if region.recommended.any():
        contour = ax.contour(
            x, z, region.recommended.astype(float), levels=[0.5], colors="white", linewidths=2.0
        )
        contour.set(path_effects=outline)
    handles = [
        plt.Line2D(
            [],
            [],
            color="white",
            lw=2.0,
            path_effects=outline,
            label=f"recommended band (θ2 ≥ {min_deg:.0f}°)",
        )
    ]
    if marked_height is not None:
        height, interval = marked_height
        ax.axhline(height, color="black", lw=0.8, ls="--")
        if interval is not None:
            ax.plot(interval, (height, height), color="black", lw=3.0, solid_capstyle="butt")
            label = f"Z_T = {height:.3f} m: X_T {interval[0]:.2f} to {interval[1]:.2f} m"
        else:
            label = f"Z_T = {height:.3f} m: no recommended X_T"
        handles.append(plt.Line2D([], [], color="black", lw=3.0, label=label))
    handles.append(plt.Rectangle((0, 0), 1, 1, color="#d9d9d9", label="change not possible"))
    ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.9)
    ax.set_xlabel("X_T: attachment docking spot ahead of the base (m)")
    ax.set_ylabel("Z_T: height above the base (m)")
    ax.set_title(
        f"Where to park the robot: {attachment_name}, RZ_T = {math.degrees(region.rz_t_rad):.1f}°",
        fontsize=11,
    )
    fig.savefig(path)
    plt.close(fig)
    return path
