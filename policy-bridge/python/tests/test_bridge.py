"""The embodirsi package: a Python policy served over shared memory to real processes,
and the Python client against the Rust policy process."""
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import embodirsi

ROOT = Path(__file__).resolve().parents[3]
CAMERAS = ["cam_high", "cam_left_wrist", "cam_right_wrist"]


def images(side=224, value=7):
    return {c: np.full((side, side, 3), value, dtype=np.uint8) for c in CAMERAS}


def python_policy_process(name, body, max_requests):
    code = "\n".join(
        [
            "import numpy as np, embodirsi",
            "def policy(obs):",
            textwrap.indent(textwrap.dedent(body).strip(), "    "),
            f"embodirsi.serve({name!r}, policy, max_requests={max_requests})",
        ]
    )
    return subprocess.Popen([sys.executable, "-c", code])


def test_a_python_policy_process_answers_with_numpy_chunks():
    name = f"py-policy-{os.getpid()}"
    body = """
    assert obs["state"].dtype == np.float32 and obs["state"].shape == (14,)
    assert set(obs["images"]) == {"cam_high", "cam_left_wrist", "cam_right_wrist"}
    assert obs["images"]["cam_high"].shape == (224, 224, 3) and obs["images"]["cam_high"].dtype == np.uint8
    assert obs["prompt"] == "Put the carrot in the basket."
    mean = obs["images"]["cam_high"].mean()
    return np.tile(obs["state"], (50, 1)) + mean  # float32 + float64: converted back
    """
    proc = python_policy_process(name, body, max_requests=3)
    try:
        client = embodirsi.Client(name, timeout_s=10)
        state = np.linspace(-1, 1, 14, dtype=np.float32)
        for step in range(3):
            out = client.infer(state, images(value=2), prompt="Put the carrot in the basket.", step=step)
            assert out["actions"].shape == (50, 14) and out["actions"].dtype == np.float32
            assert np.allclose(out["actions"][0], state + 2.0)
            assert out["start_step"] == step
        assert proc.wait(timeout=10) == 0
    finally:
        proc.kill()


def test_an_exception_in_the_policy_reaches_the_client_and_serving_goes_on():
    name = f"py-fail-{os.getpid()}"
    body = """
    if obs["step"] == 1:
        raise ValueError("no grasp found")
    return np.zeros((50, 14))
    """
    proc = python_policy_process(name, body, max_requests=3)
    try:
        client = embodirsi.Client(name, timeout_s=10)
        state = np.zeros(14)
        assert client.infer(state, images(), step=0)["actions"].shape == (50, 14)
        with pytest.raises(RuntimeError, match="no grasp found"):
            client.infer(state, images(), step=1)
        assert client.infer(state, images(), step=2)["actions"].shape == (50, 14)
    finally:
        proc.kill()


def test_wrong_shapes_are_refused_with_a_clear_error():
    name = f"py-shape-{os.getpid()}"
    proc = python_policy_process(name, "return np.zeros((50, 7))", max_requests=1)
    try:
        client = embodirsi.Client(name, timeout_s=10)
        with pytest.raises(RuntimeError, match=r"\(H, 14\)"):
            client.infer(np.zeros(14), images())
        with pytest.raises(ValueError, match="expected 14"):
            client.infer(np.zeros(13), images())
    finally:
        proc.kill()


def test_the_python_client_talks_to_the_rust_policy_process():
    binary = os.environ.get("EMBODIRSI_POLICY_BIN", str(ROOT / "target/debug/embodirsi-policy"))
    if not Path(binary).exists():
        subprocess.run(["cargo", "build", "-p", "policy-bridge", "--bin", "embodirsi-policy"], cwd=ROOT, check=True)
    name = f"rust-policy-{os.getpid()}"
    proc = subprocess.Popen([binary, "--shm", name], stdout=subprocess.DEVNULL)
    try:
        client = embodirsi.Client(name, timeout_s=10)
        state = np.arange(14, dtype=np.float32)
        t0 = time.perf_counter()
        out = client.infer(state, images(480), step=9)
        assert time.perf_counter() - t0 < 1.0
        assert out["actions"].shape == (50, 14) and np.array_equal(out["actions"][49], state)
    finally:
        proc.kill()


def test_no_policy_is_a_connection_error():
    with pytest.raises(ConnectionError, match="no policy server"):
        embodirsi.Client(f"nobody-{os.getpid()}", timeout_s=0.2)


def free_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_python_policy_served_over_websocket_is_evaluated_by_the_rust_loop(tmp_path):
    """`serve_websocket` speaks openpi's protocol: `embodirsi eval --policy ws://...`
    runs the paper's evaluation through it, as through an openpi server (the adapter
    `embodirsi.lerobot` serves a LeRobot policy this way)."""
    port = free_port()
    seen = tmp_path / "seen.txt"
    code = "\n".join(
        [
            "import numpy as np, embodirsi",
            "def policy(obs):",
            "    assert obs['images']['cam_high'].shape == (224, 224, 3), obs['images']['cam_high'].shape",
            f"    open({str(seen)!r}, 'a').write(obs['prompt'] + '\\n')",
            "    return np.tile(obs['state'], (50, 1))",
            f"embodirsi.serve_websocket('127.0.0.1:{port}', policy)",
        ]
    )
    server = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.time() + 20
        import socket

        while socket.socket().connect_ex(("127.0.0.1", port)) != 0:
            assert time.time() < deadline and server.poll() is None, "the server did not start"
            time.sleep(0.1)
        exe = os.environ.get("EMBODIRSI_BIN", str(ROOT / "target/debug/embodirsi"))
        out = tmp_path / "eval"
        run = subprocess.run(
            [exe, "eval", "--scene", "s3", "--task", "S3-2", "--policy", f"ws://127.0.0.1:{port}"]
            + ["--episodes", "1", "--max-seconds", "2", "--image-size", "224", "--out", str(out)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert run.returncode == 0, run.stderr
        assert (out / "report.json").exists()
        prompts = seen.read_text().splitlines()
        # 2 s at 50 Hz, a whole 50-step chunk per request: two requests.
        assert len(prompts) == 2 and set(prompts) == {"Put the pencil case in the metal box."}, prompts
    finally:
        server.kill()
        server.wait()
