"""Training scenarios: where an attempt starts (assets/scenarios.toml), by name, or drawn from a
seed (issue 19: the attachment's position, RZ_T from 60 to 85 deg, the robot some metres off)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from console.config import ConfigError, assets_dir, read_config_file
from console.training.live import Scenario

SCENARIOS_FILE = "scenarios.toml"
RZ_RANGE_DEG = (60.0, 85.0)  # the lying angles of SPEC 2.1's method
BASE_DISTANCE_M = (3.8, 5.5)  # from {T}: the robot starts out of reach


def load_scenarios(
    path: Path | None = None, attachments: tuple[str, ...] = ()
) -> dict[str, Scenario]:
    """Every named scenario; ConfigError naming the file and key on bad input (an attachment not
    in ``attachments``, where given)."""
    path = path or assets_dir() / SCENARIOS_FILE
    root = read_config_file(path)
    scenarios = {}
    for name, table in root.tables():
        attachment = table.text("attachment")
        if attachments and attachment not in attachments:
            raise table.fail("attachment", f"no such attachment {attachment!r}")
        x, y, heading, rz = table.numbers("tee", (4,))
        if not RZ_RANGE_DEG[0] <= rz <= RZ_RANGE_DEG[1]:
            raise table.fail("tee", f"RZ_T must be {RZ_RANGE_DEG[0]:g}-{RZ_RANGE_DEG[1]:g} deg")
        bx, by, yaw = table.triple("base")
        scenarios[name] = Scenario(
            name,
            attachment,
            (x, y, math.radians(heading), math.radians(rz)),
            (bx, by, math.radians(yaw)),
            description=table.text("description") if table.has("description") else "",
        )
        table.done()
    if not scenarios:
        raise ConfigError(f"{path.name}: no scenario")
    return scenarios


def drawn_scenario(seed: int, attachment: str) -> Scenario:
    """A scenario drawn from ``seed``: the attachment within a metre of the origin, turned up to
    20 deg, RZ_T from 60 to 85 deg; the base 3.8-5.5 m behind it, off its line by up to 0.8 m and
    turned up to 25 deg. The same seed, the same scenario."""
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(-1.0, 1.0, 2)
    heading = math.radians(rng.uniform(-20.0, 20.0))
    rz = math.radians(rng.uniform(*RZ_RANGE_DEG))
    distance = rng.uniform(*BASE_DISTANCE_M)
    side = rng.uniform(-0.8, 0.8)
    yaw = math.radians(rng.uniform(-25.0, 25.0))
    return Scenario(
        f"drawn from seed {seed}",
        attachment,
        (float(x), float(y), heading, rz),
        (float(x - distance), float(y + side), yaw),
        description=f"{attachment}, drawn from seed {seed}",
    )
