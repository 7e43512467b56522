"""Checks a video dataset written by embodirsi with pyarrow and ffprobe, as LeRobot lays them out."""
import json
import subprocess
import sys

import pyarrow.parquet as pq

root = sys.argv[1]
info = json.load(open(f"{root}/meta/info.json"))
assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4", info["video_path"]
cam = info["features"]["observation.images.cam_high"]
assert cam["dtype"] == "video" and cam["info"]["video.pix_fmt"] == "yuv420p", cam
data = pq.read_table(f"{root}/data/chunk-000/file-001.parquet")
assert "observation.images.cam_high" not in data.schema.names, data.schema.names
episodes = pq.read_table(f"{root}/meta/episodes/chunk-000/file-000.parquet").to_pydict()
key = "videos/observation.images.cam_high"
assert episodes[f"{key}/file_index"] == [0, 1], episodes[f"{key}/file_index"]
assert episodes[f"{key}/to_timestamp"] == [0.6, 0.4], episodes[f"{key}/to_timestamp"]
for e, n in [(0, 30), (1, 20)]:
    path = f"{root}/videos/observation.images.cam_high/chunk-000/file-{e:03d}.mp4"
    out = subprocess.run(["ffprobe", "-v", "error", "-select_streams", "v:0", "-count_packets",
                          "-show_entries", "stream=nb_read_packets,codec_name,width,height,r_frame_rate",
                          "-of", "json", path], capture_output=True, text=True, check=True)
    s = json.loads(out.stdout)["streams"][0]
    assert int(s["nb_read_packets"]) == n and s["width"] == 64 and s["height"] == 48 and s["r_frame_rate"] == "50/1", s
    assert s["codec_name"] == cam["info"]["video.codec"], s
print("ok")
