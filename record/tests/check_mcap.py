"""Reads an MCAP written by embodirsi with the official mcap reader; checks channels and schemas."""
import json
import sys

from mcap.reader import make_reader

with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    expected = {
        "/joint_states": "embodirsi.JointStates",
        "/events": "foxglove.Log",
        "/tf": "foxglove.FrameTransforms",
        "/episode": "embodirsi.Episode",
        "/camera/cam_high": "foxglove.CompressedImage",
    }
    for topic, schema in expected.items():
        assert topics.get(topic) == schema, (topic, topics)
    counts = {}
    for schema, channel, message in reader.iter_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        body = json.loads(message.data)
        if channel.topic == "/joint_states":
            assert len(body["position"]) == 14 and body["name"][0] == "left_waist"
    assert counts["/joint_states"] == 10, counts
    print("ok", sorted(counts.items()))
