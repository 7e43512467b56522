"""EmbodiRSI from Python: serve a Python callable as a policy to the control loop over
shared memory (`serve`), call a policy process (`Client`), and run a stage's shards on a
Ray cluster (`embodirsi.ray`, with the `ray` extra)."""

from ._embodirsi import PROTOCOL_VERSION, Client, serve

__all__ = ["PROTOCOL_VERSION", "Client", "serve"]
