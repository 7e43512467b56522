"""A stage's shards as Ray tasks, and their merge (``pip install 'embodirsi[ray]'``).

    import embodirsi.ray
    result = embodirsi.ray.run_stage(
        ["eval", "--scene", "s3", "--policy", "/shared/ckpt", "--episodes", "50"],
        out="/shared/eval-r2", shards=10, cpus_per_shard=2)
    result["merged"]  # /shared/eval-r2/merged: the one-machine report, byte for byte

or from a shell: ``python -m embodirsi.ray --out DIR --shards N -- eval ...``.

Each shard is one Ray task that needs ``cpus_per_shard`` CPUs and runs the command line
``embodirsi <stage> --threads C --num-shards N --shard-index I --out OUT/shard-I.partial``,
then renames the folder to ``OUT/shard-I`` when the command exits 0. So:

- a shard whose ``shard-I`` exists is done: a rerun of the driver skips it (resumes);
- a task whose worker dies (a node lost, a process killed) is retried by Ray up to
  ``max_retries`` times; the retry starts from an empty ``.partial`` folder, and the
  shard's command dies with its worker (``PR_SET_PDEATHSIG``), so no orphan writes into
  it; the other shards' results are never touched;
- a shard whose command fails (exit status not 0) fails the stage, with its log
  (``OUT/logs/shard-I.log``) named: that is a bad input, not a lost node.

The merge (``report merge-shards`` for ``eval``, ``dataset merge`` in shard order for
``collect``, ``merge-rollouts`` for an RSI round's ``rollouts``) runs on the driver into ``OUT/merged``. Shards and seeds are the command
line's (``--num-shards``), so the result equals the one-process run, whatever ran where.
Every node needs the ``embodirsi`` binary (``exe``) and the shared ``out`` folder.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

#: The stages that shard, and the command that joins their shards.
MERGE = {"eval": ["report", "merge-shards"], "collect": ["dataset", "merge"], "rollouts": ["merge-rollouts"]}
#: Flags the driver sets for each shard; a stage must leave them out.
RESERVED = ("--out", "--num-shards", "--shard-index", "--threads")


class ShardFailed(RuntimeError):
    """A shard's command exited with an error (its log says why)."""


def _die_with_parent() -> None:
    # PR_SET_PDEATHSIG = 1: the shard's process gets SIGKILL when the worker dies.
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)


def check_stage(stage: Sequence[str]) -> str:
    """The stage's name, or ValueError: ``eval``, ``collect`` or ``rollouts``, without
    the flags the driver sets."""
    if not stage or stage[0] not in MERGE:
        raise ValueError(f"the stage {list(stage[:1])}: expected `eval ...`, `collect ...` or `rollouts ...`")
    for a in stage:
        for flag in RESERVED:
            if a == flag or a.startswith(flag + "="):
                raise ValueError(f"the stage's {flag}: the driver sets it; leave it out")
    return stage[0]


def find_exe(exe: Optional[str] = None) -> str:
    """The embodirsi binary: ``exe``, $EMBODIRSI_EXE, or ``embodirsi`` on the PATH."""
    found = exe or os.environ.get("EMBODIRSI_EXE") or shutil.which("embodirsi")
    if not found:
        raise FileNotFoundError("no embodirsi binary: pass exe=, set EMBODIRSI_EXE or put it on the PATH")
    return found


def shard_command(exe: str, stage: Sequence[str], shards: int, index: int, cpus: int, out: str) -> list:
    """Shard ``index``'s command line, writing into ``out``."""
    return [exe, *stage, "--threads", str(cpus), "--num-shards", str(shards), "--shard-index", str(index), "--out", out]


def run_shard(exe: str, stage: Sequence[str], shards: int, index: int, cpus: int, out: str) -> dict:
    """One shard, as a Ray task runs it (also callable without Ray)."""
    root = Path(out)
    final = root / f"shard-{index}"
    if final.exists():
        return {"index": index, "skipped": True, "seconds": 0.0}
    partial = root / f"shard-{index}.partial"
    shutil.rmtree(partial, ignore_errors=True)
    (root / "logs").mkdir(parents=True, exist_ok=True)
    log = root / "logs" / f"shard-{index}.log"
    started = time.monotonic()
    with open(log, "ab") as f:
        f.write(f"=== shard {index} of {shards} on {os.uname().nodename}, pid {os.getpid()}\n".encode())
        f.flush()
        code = subprocess.run(
            shard_command(exe, stage, shards, index, cpus, str(partial)),
            stdout=f,
            stderr=subprocess.STDOUT,
            preexec_fn=_die_with_parent,
        ).returncode
    if code != 0:
        raise ShardFailed(f"shard {index} exited with status {code}: see {log}")
    os.rename(partial, final)
    return {"index": index, "skipped": False, "seconds": time.monotonic() - started}


def merge(exe: str, stage_name: str, out: str, shards: int, merged: Optional[str] = None) -> dict:
    """Joins the shards (in shard order) into ``merged`` (default ``out/merged``)."""
    root = Path(out)
    if merged is None:
        # The driver's own folder: a rerun merges again.
        merged = root / "merged"
        shutil.rmtree(merged, ignore_errors=True)
    elif Path(merged).exists() and any(Path(merged).iterdir()):
        raise ValueError(f"--merged {merged}: holds files already; name a new folder")
    merged = Path(merged)
    started = time.monotonic()
    inputs = [str(root / f"shard-{i}") for i in range(shards)]
    r = subprocess.run([exe, *MERGE[stage_name], "--out", str(merged), *inputs], capture_output=True, text=True)
    if r.returncode != 0:
        raise ShardFailed(f"the merge failed: {r.stderr.strip()}")
    return {"merged": str(merged), "seconds": time.monotonic() - started}


def run_stage(
    stage: Sequence[str],
    out: str,
    shards: int,
    cpus_per_shard: int = 1,
    exe: Optional[str] = None,
    max_retries: int = 3,
    address: Optional[str] = None,
    merged: Optional[str] = None,
) -> dict:
    """Runs ``stage`` as ``shards`` Ray tasks and merges them (see the module docs).
    Connects to ``address`` (``auto``: a running cluster) unless Ray is initialised;
    returns ``{"merged", "shards": [...], "merge_seconds", "seconds"}``."""
    import ray

    name = check_stage(stage)
    if shards < 1:
        raise ValueError(f"shards = {shards}: expected at least 1")
    if cpus_per_shard < 1:
        raise ValueError(f"cpus_per_shard = {cpus_per_shard}: expected at least 1")
    exe = find_exe(exe)
    out = str(Path(out).resolve())
    Path(out, "logs").mkdir(parents=True, exist_ok=True)
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    task = ray.remote(num_cpus=cpus_per_shard, max_retries=max_retries, retry_exceptions=False)(run_shard)
    started = time.monotonic()
    results = ray.get([task.remote(exe, list(stage), shards, i, cpus_per_shard, out) for i in range(shards)])
    m = merge(exe, name, out, shards, merged)
    return {
        "merged": m["merged"],
        "shards": results,
        "merge_seconds": m["seconds"],
        "seconds": time.monotonic() - started,
    }


def main(argv: Optional[Sequence[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--" not in argv:
        print("usage: python -m embodirsi.ray --out DIR --shards N [--cpus C] [--address A] -- eval|collect ...",
              file=sys.stderr)
        return 2
    split = argv.index("--")
    p = argparse.ArgumentParser(prog="python -m embodirsi.ray", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="shared folder for the shards, their logs and merged/")
    p.add_argument("--shards", type=int, required=True, help="number of shards (Ray tasks)")
    p.add_argument("--cpus", type=int, default=1, help="CPUs per shard (and its --threads)")
    p.add_argument("--address", default=None, help="a Ray cluster's address (auto: the running one)")
    p.add_argument("--exe", default=None, help="the embodirsi binary on every node")
    p.add_argument("--max-retries", type=int, default=3, help="retries of a shard whose worker died")
    p.add_argument("--merged", default=None, help="where the merge writes (default: OUT/merged)")
    a = p.parse_args(argv[:split])
    try:
        r = run_stage(argv[split + 1 :], a.out, a.shards, a.cpus, a.exe, a.max_retries, a.address, a.merged)
    except (ValueError, FileNotFoundError, ShardFailed) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(json.dumps(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
