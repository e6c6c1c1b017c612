#!/usr/bin/env python3
"""Writes the AprilTag 36h11 assets (PNG texture, OBJ quad, MTL) under models/tags/.

The files are committed; rerun after changing systems/apriltag.py. Usage:
    python tools/make_tags.py [--ids 0-15] [--out models/tags]
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from systems.apriltag import NUM_IDS, TAGS_DIR, write_tag_assets  # noqa: E402


def parse_ids(text: str) -> list:
    ids = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        ids.extend(range(int(lo), int(hi or lo) + 1))
    return ids


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ids", default="0-15", help="ids or ranges, e.g. 0-5,12")
    p.add_argument("--out", default=TAGS_DIR)
    a = p.parse_args(argv)
    ids = parse_ids(a.ids)
    bad = [i for i in ids if not 0 <= i < NUM_IDS]
    if bad:
        p.error(f"--ids: {bad} not in 0..{NUM_IDS - 1}")
    for i in ids:
        write_tag_assets(i, a.out)
    print(f"wrote {len(ids)} tags to {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
