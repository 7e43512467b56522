"""openpi's own client (openpi_client.WebsocketClientPolicy) against our server."""
import sys

import numpy as np
from openpi_client import image_tools, websocket_client_policy

port = int(sys.argv[1])
policy = websocket_client_policy.WebsocketClientPolicy(host="127.0.0.1", port=port)
meta = policy.get_server_metadata()
assert meta["embodirsi_protocol"] == 1, meta
img = np.random.default_rng(0).integers(0, 255, size=(480, 640, 3), dtype=np.uint8)
chw = image_tools.convert_to_uint8(image_tools.resize_with_pad(img, 224, 224)).transpose(2, 0, 1)
state = np.linspace(-1, 1, 14).astype(np.float32)
obs = {"state": state, "images": {c: chw for c in ["cam_high", "cam_left_wrist", "cam_right_wrist"]},
       "prompt": "Put the pencil case in the metal box."}
for _ in range(3):
    out = policy.infer(obs)
    assert out["actions"].shape == (50, 14), out["actions"].shape
    assert np.allclose(out["actions"][7], state), out["actions"][7]
    assert out["policy_timing"]["infer_ms"] >= 0
print("ok")
