"""``python -m console.description [--check]``: write urdf/ and meshes/ from assets/, or
check them."""

import argparse
import sys

from console.description.build import stale_files, write_description

parser = argparse.ArgumentParser(prog="python -m console.description", description=__doc__)
parser.add_argument(
    "--check", action="store_true", help="only list files that are not current; exit 1 if any"
)
args = parser.parse_args()
if args.check:
    stale = stale_files()
    for path in stale:
        print(f"not current: {path}")
    sys.exit(1 if stale else 0)
for path in write_description():
    print(f"wrote {path}")
