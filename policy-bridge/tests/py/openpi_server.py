"""A policy server speaking openpi's protocol (as openpi's WebsocketPolicyServer does),
for our client to talk to: metadata first, msgpack-numpy replies, errors as text frames."""
import sys
import traceback

import numpy as np
import websockets.sync.server
from openpi_client import msgpack_numpy

API_KEY = sys.argv[1] if len(sys.argv) > 1 else None


def handler(ws):
    if API_KEY is not None and ws.request.headers.get("Authorization") != f"Api-Key {API_KEY}":
        ws.close(code=1008, reason="bad api key")
        return
    packer = msgpack_numpy.Packer()
    ws.send(packer.pack({"reset_pose": [0.0, -1.5, 1.5, 0.0, 0.0, 0.0]}))
    while True:
        try:
            obs = msgpack_numpy.unpackb(ws.recv())
        except websockets.ConnectionClosed:
            return
        try:
            if obs["prompt"] == "fail":
                raise ValueError("the policy failed on purpose")
            images = obs["images"]
            assert set(images) == {"cam_high", "cam_left_wrist", "cam_right_wrist"}, set(images)
            assert images["cam_high"].shape == (3, 224, 224) and images["cam_high"].dtype == np.uint8
            mean = float(images["cam_high"].mean())
            actions = np.tile(obs["state"], (50, 1)) + np.arange(50)[:, None] * 0.001
            actions[:, 13] = mean / 255.0
            ws.send(packer.pack({"actions": actions, "policy_timing": {"infer_ms": 1.5}, "server_timing": {"infer_ms": 2.0}}))
        except Exception:
            ws.send(traceback.format_exc())
            ws.close()
            return


with websockets.sync.server.serve(handler, "127.0.0.1", 0, compression=None, max_size=None) as server:
    print(server.socket.getsockname()[1], flush=True)
    server.serve_forever()
