"""How a stage scales on Ray: ``python -m embodirsi.bench_scale --exe target/release/embodirsi``.

Runs the same collection (demonstrations of every subtask of a scene) and the same
evaluation (trials of a checkpoint trained on that collection) through
``embodirsi.ray.run_stage`` on a local Ray instance of 1 and then 2 CPUs, one shard per
CPU at a time, and prints demonstrations and trials per minute for each, the ratio of 2
to 1, and what the merge costs per 1,000 episodes (so that a run on many nodes can be
projected); then one JSON line. Each CPU count runs ``--repeats`` times, the order
alternating (1, 2, then 2, 1, ...) so that neither always meets a cold cache, and the
best of its runs is reported. Every run's merged output is checked against the first
run's, byte for byte: a faster run that differs is an error, not a figure.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from . import ray as er


def _files(root: Path) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _count(exe: str, dataset: str) -> int:
    info = subprocess.run([exe, "dataset", "info", dataset], capture_output=True, text=True, check=True)
    return int(json.loads(info.stdout.strip().splitlines()[-1])["episodes"])


def run(
    exe: str, out: Path, scene: str, episodes: int, eval_episodes: int, shards: int, image: int, repeats: int
) -> dict:
    import ray

    collect = ["collect", "--scene", scene, "--episodes", str(episodes), "--image-size", str(image)]
    best, first = {}, {}
    ckpt = out / "ckpt"
    order = [w for k in range(repeats) for w in ((1, 2) if k % 2 == 0 else (2, 1))]
    for run_index, workers in enumerate(order):
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        try:
            c = er.run_stage(collect, str(out / f"collect-{run_index}"), shards=shards, exe=exe)
            demos = _count(exe, c["merged"])
            if run_index == 0:
                subprocess.run(
                    [exe, "train", "--dataset", c["merged"], "--out", str(ckpt), "--epochs", "1",
                     "--image-size", str(image)],
                    check=True, capture_output=True,
                )
            stage = ["eval", "--scene", scene, "--episodes", str(eval_episodes), "--max-seconds", "4",
                     "--image-size", str(image), "--policy", str(ckpt)]
            e = er.run_stage(stage, str(out / f"eval-{run_index}"), shards=2 * shards, exe=exe)
            report = json.loads((Path(e["merged"]) / "report.json").read_text())
            trials = sum(t["trials"] for t in report["tasks"])
        finally:
            ray.shutdown()
        merged = {"collect": _files(Path(c["merged"])), "eval": (Path(e["merged"]) / "report.json").read_bytes()}
        if run_index == 0:
            first = merged
        elif merged != first:
            raise RuntimeError(f"run {run_index} ({workers} CPUs): its merged output differs from the first run's")
        shard_s = {"collect": c["seconds"] - c["merge_seconds"], "eval": e["seconds"] - e["merge_seconds"]}
        row = {
            "workers": workers,
            "demonstrations": demos,
            "demos_per_min": 60.0 * demos / shard_s["collect"],
            "trials": trials,
            "trials_per_min": 60.0 * trials / shard_s["eval"],
            "collect_merge_s_per_1000": 1000.0 * c["merge_seconds"] / max(demos, 1),
            "eval_merge_s_per_1000": 1000.0 * e["merge_seconds"] / max(trials, 1),
        }
        kept = best.get(workers)
        if kept is None:
            best[workers] = row
        else:
            for key in ("demos_per_min", "trials_per_min"):
                kept[key] = max(kept[key], row[key])
            for key in ("collect_merge_s_per_1000", "eval_merge_s_per_1000"):
                kept[key] = min(kept[key], row[key])
    rows = [best[1], best[2]]
    return {
        "repeats": repeats,
        "scene": scene,
        "shards": {"collect": shards, "eval": 2 * shards},
        "runs": rows,
        "demos_speedup": rows[1]["demos_per_min"] / rows[0]["demos_per_min"],
        "trials_speedup": rows[1]["trials_per_min"] / rows[0]["trials_per_min"],
    }


def table(r: dict) -> str:
    lines = [
        "| Ray CPUs | demonstrations / min | trials / min | merge s per 1,000 demos | merge s per 1,000 trials |",
        "|---|---|---|---|---|",
    ]
    for row in r["runs"]:
        lines.append(
            f"| {row['workers']} | {row['demos_per_min']:.1f} ({row['demonstrations']}) | "
            f"{row['trials_per_min']:.1f} ({row['trials']}) | {row['collect_merge_s_per_1000']:.1f} | "
            f"{row['eval_merge_s_per_1000']:.2f} |"
        )
    lines.append(f"\n2 CPUs / 1 CPU: demonstrations {r['demos_speedup']:.2f}x, trials {r['trials_speedup']:.2f}x")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m embodirsi.bench_scale", description=__doc__.split("\n\n")[0])
    p.add_argument("--exe", default=None, help="the embodirsi binary (a release build for figures)")
    p.add_argument("--scene", default="s3", help="scene whose subtasks are collected and evaluated")
    p.add_argument("--episodes", type=int, default=2, help="demonstrations per subtask")
    p.add_argument("--eval-episodes", type=int, default=6, help="evaluation trials per subtask")
    p.add_argument("--shards", type=int, default=4, help="collection shards (at most the scene's subtasks)")
    p.add_argument("--image-size", type=int, default=32, help="camera side, px")
    p.add_argument("--repeats", type=int, default=2, help="runs per CPU count, the order alternating")
    p.add_argument("--out", default=None, help="work folder (default: a temporary one)")
    a = p.parse_args(argv)
    exe = er.find_exe(a.exe)
    started = time.monotonic()
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        r = run(exe, out, a.scene, a.episodes, a.eval_episodes, a.shards, a.image_size, a.repeats)
    else:
        with tempfile.TemporaryDirectory() as d:
            r = run(exe, Path(d), a.scene, a.episodes, a.eval_episodes, a.shards, a.image_size, a.repeats)
    r["wall_s"] = time.monotonic() - started
    print(table(r))
    print(json.dumps(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
