"""EmbodiRSI from Python: serve a Python callable as a policy to the control loop over
shared memory (`serve`) or over the openpi websocket protocol (`serve_websocket`), call a
policy process (`Client`), serve a LeRobot policy (`python -m embodirsi.lerobot`, with
LeRobot installed), and run a stage's shards on a Ray cluster (`embodirsi.ray`, with the
`ray` extra)."""

from ._embodirsi import PROTOCOL_VERSION, Client, serve, serve_websocket

__all__ = ["PROTOCOL_VERSION", "Client", "serve", "serve_websocket"]
