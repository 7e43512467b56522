"""Loads a dataset written by embodirsi with pyarrow and checks the documented schema."""
import json
import sys

import pyarrow.parquet as pq

root = sys.argv[1]
info = json.load(open(f"{root}/meta/info.json"))
assert info["codebase_version"] == "v3.0", info["codebase_version"]
fps = info["fps"]
data = pq.read_table(f"{root}/data/chunk-000/file-000.parquet")
names = data.schema.names
for col in ["observation.state", "action", "observation.velocity", "observation.effort",
            "observation.images.cam_high", "timestamp", "frame_index", "episode_index",
            "index", "task_index", "intervention", "control_source"]:
    assert col in names, (col, names)
assert str(data.schema.field("observation.state").type) == "fixed_size_list<element: float>[14]"
assert str(data.schema.field("observation.images.cam_high").type) == "struct<bytes: binary, path: string>"
assert str(data.schema.field("timestamp").type) == "float"
rows = data.to_pydict()
for ts, fi in zip(rows["timestamp"], rows["frame_index"]):
    assert abs(ts - fi / fps) < 1e-6, (ts, fi)
assert rows["observation.images.cam_high"][0]["bytes"][:4] == b"\x89PNG"
episodes = pq.read_table(f"{root}/meta/episodes/chunk-000/file-000.parquet").to_pydict()
assert episodes["episode_index"][:2] == [0, 1], episodes["episode_index"]
assert episodes["data_source"][0] == "demo"
tasks = pq.read_table(f"{root}/meta/tasks.parquet").to_pandas()
assert list(tasks.index)[0] == "Put the pencil case in the metal box.", tasks
stats = json.load(open(f"{root}/meta/stats.json"))
assert len(stats["observation.state"]["mean"]) == 14
print("ok", info["total_episodes"], info["total_frames"])
