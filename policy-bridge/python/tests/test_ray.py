"""embodirsi.ray against a real local Ray instance (ray.init(num_cpus=2), loopback): a
collection and an evaluation sharded three ways equal the one-process runs (the
datasets' files and the report byte for byte), also when a shard's Ray worker is
killed mid-shard (Ray retries that shard alone; the others' results stay); a finished
shard is not run again; a bad stage is refused."""
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

import ray  # the `ray` extra: pip install './policy-bridge/python[ray]' (scripts/test.sh does)

import embodirsi.ray as er

ROOT = Path(__file__).resolve().parents[3]
EXE = str(ROOT / "target" / "debug" / "embodirsi")
COLLECT = ["collect", "--scene", "s3", "--episodes", "1", "--image-size", "16"]


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def files(root):
    """Every file of a dataset but the collection's own attempts log, by relative path."""
    root = Path(root)
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != "attempts.jsonl"
    }


def kill_worker_of(marker, killed):
    """Kills, once, the Ray worker whose child's command line holds ``marker``."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not killed:
        for pid in os.listdir("/proc"):
            if not pid.isdigit():
                continue
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
                if marker.encode() in cmd and b"--shard-index" in cmd:
                    # Let it get going: it has written something into its .partial folder.
                    time.sleep(1.0)
                    ppid = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
                    os.kill(ppid, signal.SIGKILL)
                    killed.append((int(pid), ppid))
                    return
            except (FileNotFoundError, ProcessLookupError, PermissionError, IndexError):
                continue
        time.sleep(0.05)


def test_a_sharded_collection_and_evaluation_equal_one_process_with_a_worker_killed(cluster, tmp_path):
    one = tmp_path / "one"
    subprocess.run([EXE, *COLLECT, "--threads", "1", "--out", str(one)], check=True, capture_output=True)

    killed = []
    watcher = threading.Thread(target=kill_worker_of, args=("shard-1.partial", killed))
    watcher.start()
    r = er.run_stage(COLLECT, str(tmp_path / "ray"), shards=3, exe=EXE)
    watcher.join()
    assert killed, "the test never saw shard 1 running"
    assert files(r["merged"]) == files(one)
    # Shard 1 ran twice (the killed attempt, then Ray's retry); the others once.
    runs = [(tmp_path / "ray" / "logs" / f"shard-{i}.log").read_text().count("=== shard") for i in range(3)]
    assert runs == [1, 2, 1], runs

    # A rerun finds every shard done and only merges.
    again = er.run_stage(COLLECT, str(tmp_path / "ray"), shards=3, exe=EXE)
    assert all(s["skipped"] for s in again["shards"])
    assert files(again["merged"]) == files(one)

    # An evaluation of a checkpoint trained on the collection, sharded three ways.
    ckpt = tmp_path / "ckpt"
    subprocess.run(
        [EXE, "train", "--dataset", str(one), "--out", str(ckpt), "--epochs", "1", "--image-size", "16"],
        check=True,
        capture_output=True,
    )
    stage = ["eval", "--scene", "s3", "--task", "S3-2,S3-1", "--episodes", "2", "--max-seconds", "0.4"]
    stage += ["--image-size", "16", "--policy", str(ckpt)]
    whole = tmp_path / "whole"
    subprocess.run([EXE, *stage, "--out", str(whole)], check=True, capture_output=True)
    e = er.run_stage(stage, str(tmp_path / "eval"), shards=3, exe=EXE)
    assert (Path(e["merged"]) / "report.json").read_bytes() == (whole / "report.json").read_bytes()


def test_a_bad_stage_is_refused_and_a_failing_shard_names_its_log(cluster, tmp_path):
    with pytest.raises(ValueError, match="expected `eval ...` or `collect ...`"):
        er.run_stage(["train"], str(tmp_path / "a"), shards=2, exe=EXE)
    with pytest.raises(ValueError, match="the driver sets it"):
        er.run_stage([*COLLECT, "--out", "x"], str(tmp_path / "b"), shards=2, exe=EXE)
    with pytest.raises(Exception, match="shard-0.log"):
        er.run_stage(["collect", "--scene", "no-such-scene", "--episodes", "1"], str(tmp_path / "c"), shards=1, exe=EXE)
