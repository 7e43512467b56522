#!/usr/bin/env python3
"""The arm and grasp mode of each demonstration of a `collect` dataset against its reset:
which arm moved (the larger summed joint travel of the action, indices 0-5 left, 7-12
right), whether the stored program was repaired for the reset (attempts.jsonl), and the
arm's joints at the first gripper close, one line per episode sorted by the reset group's
x offset, then the counts per x band. Shows where the demonstrations switch modes, the
averaging an L1 head cannot resolve (issue 42, item 3).

Usage: scripts/demo-modes.py DATASET GROUP   (e.g. a `collect --task S3-1` folder, bottle)
Needs pyarrow and numpy (the tests' venv has them: target/py-data/bin/python)."""
import glob
import json
import sys

import numpy as np
import pyarrow.parquet as pq


def main(dataset, group):
    accepted = {}
    with open(f"{dataset}/attempts.jsonl") as f:
        for line in f:
            a = json.loads(line)
            if a["accepted"]:
                accepted[a["episode_index"]] = a
    table = pq.ParquetDataset(sorted(glob.glob(f"{dataset}/data/*/*.parquet"))).read(
        columns=["episode_index", "action"])
    episodes = np.array(table.column("episode_index").to_pylist())
    actions = np.array(table.column("action").to_pylist())
    rows = []
    for e in sorted(set(episodes.tolist())):
        a = actions[episodes == e]
        travel = [np.abs(np.diff(a[:, lo:lo + 6], axis=0)).sum() for lo in (0, 7)]
        arm, lo = ("left", 0) if travel[0] > travel[1] else ("right", 7)
        grip = a[:, lo + 6]
        close = int(np.argmax(grip < grip[0] - 0.5 * (grip[0] - grip.min())))
        dx, dy, _ = accepted[e]["reset"][group]
        rows.append((dx, dy, e, arm, accepted[e]["repaired"], a[close, lo:lo + 6]))
    rows.sort(key=lambda r: r[0])
    for dx, dy, e, arm, repaired, q in rows:
        print(f"episode {e:3d}  dx {dx * 100:+5.1f} cm  dy {dy * 100:+5.1f} cm  {arm:5}  "
              f"repaired {str(repaired):5}  joints at the close {np.round(q, 2)}")
    xs = sorted(r[0] for r in rows)
    edges = np.linspace(xs[0], xs[-1] + 1e-9, 4)
    for lo, hi in zip(edges[:-1], edges[1:]):
        band = [r for r in rows if lo <= r[0] < hi]
        print(f"dx in [{lo * 100:+.1f}, {hi * 100:+.1f}) cm: {len(band)} episodes, "
              f"left {sum(r[3] == 'left' for r in band)}, right {sum(r[3] == 'right' for r in band)}, "
              f"repaired {sum(r[4] for r in band)}")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
