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

    # An RSI round's monitored rollouts of it, sharded three ways: the one-process records.
    stage = ["rollouts", "--scene", "s3", "--task", "S3-2", "--per-task", "3", "--retain", "1"]
    stage += ["--max-seconds", "20", "--image-size", "16", "--policy", str(ckpt)]
    whole = tmp_path / "rollouts-whole"
    subprocess.run([EXE, *stage, "--out", str(whole)], check=True, capture_output=True)
    r = er.run_stage(stage, str(tmp_path / "rollouts"), shards=3, exe=EXE)
    assert (Path(r["merged"]) / "rollouts.jsonl").read_bytes() == (whole / "rollouts.jsonl").read_bytes()


def test_a_bad_stage_is_refused_and_a_failing_shard_names_its_log(cluster, tmp_path):
    with pytest.raises(ValueError, match="expected `eval ...`, `collect ...` or `rollouts ...`"):
        er.run_stage(["train"], str(tmp_path / "a"), shards=2, exe=EXE)
    with pytest.raises(ValueError, match="the driver sets it"):
        er.run_stage([*COLLECT, "--out", "x"], str(tmp_path / "b"), shards=2, exe=EXE)
    with pytest.raises(Exception, match="shard-0.log"):
        er.run_stage(["collect", "--scene", "no-such-scene", "--episodes", "1"], str(tmp_path / "c"), shards=1, exe=EXE)


SPEC = """
scene = "s3"
task = "S3-2"
seed = 0
threads = 2
rounds = 1

[scene_check]
attempts = 1
image_size = 32

[motion]
episodes = 2
image_size = 32

[train]
epochs = 12
image_size = 16

[eval]
episodes = 2
max_seconds = 8.0
image_size = 32

[round]
rollouts = 4
retain = 2
max_seconds = 20.0
episodes = 2
epochs = 2
value_epochs = 1
"""


def test_the_supervisor_runs_its_sharded_skills_as_ray_tasks(cluster, tmp_path):
    """A workflow whose rollouts and evaluations run as Ray shards (the job is the Ray
    driver, connected to the running instance) ends with the reports and the rollout
    records of the same workflow run in one process each."""
    import json
    import sys

    def run(name, text):
        spec = tmp_path / f"{name}.toml"
        spec.write_text(text)
        run_dir = tmp_path / name
        for args in (["init", "--spec", str(spec)], ["run"]):
            r = subprocess.run([EXE, "workflow", *args, "--run", str(run_dir)], capture_output=True, text=True)
            assert r.returncode == 0, r.stdout + r.stderr
        return run_dir

    plain = run("plain", SPEC)
    table = f'\n[cluster]\nbackend = "ray"\nshards = 2\naddress = "auto"\npython = "{sys.executable}"\n'
    sharded = run("sharded", SPEC + table + 'skills = ["rollouts", "eval"]\n')

    def trials(run_dir, name):
        report = json.loads((run_dir / name / "report.json").read_text())
        return report["trials"], report["tasks"]

    for name in ("eval", "r1/eval"):
        assert trials(sharded, name) == trials(plain, name), name
    records = "r1/rollouts/rollouts.jsonl"
    assert (sharded / records).read_bytes() == (plain / records).read_bytes()
    # Those skills' jobs were the Ray driver's, their shards in the job's folder.
    jobs = json.loads(
        subprocess.run([EXE, "workflow", "jobs", "--run", str(sharded)], capture_output=True, text=True, check=True)
        .stdout.strip()
        .splitlines()[-1]
    )
    by_skill = {j["skill"]: j for j in jobs}
    for skill in ("eval", "r1/rollouts", "r1/eval"):
        assert by_skill[skill]["argv"][1:3] == ["-m", "embodirsi.ray"], by_skill[skill]["argv"]
        assert (sharded / ".jobs" / str(by_skill[skill]["id"]) / "shards" / "shard-1").is_dir(), skill
    assert by_skill["r1/motion"]["argv"][1] == "collect"
