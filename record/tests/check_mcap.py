"""Reads an MCAP written by embodirsi with the official mcap reader and prints, as one
JSON object, its channels with their schema names and encodings, its metadata, and every
message in log-time order (topic, log and publish time, sequence, the decoded JSON body;
image payloads decoded from base64 into hex), for the Rust test to compare with what it
wrote."""
import base64
import json
import sys

from mcap.reader import make_reader

with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    channels = {
        c.topic: {"schema": summary.schemas[c.schema_id].name, "encoding": c.message_encoding}
        for c in summary.channels.values()
    }
    metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    messages = []
    for schema, channel, message in reader.iter_messages(log_time_order=True):
        body = json.loads(message.data)
        if schema.name == "foxglove.CompressedImage":
            body["data"] = base64.b64decode(body["data"]).hex()
        messages.append(
            {
                "topic": channel.topic,
                "log_time": message.log_time,
                "publish_time": message.publish_time,
                "sequence": message.sequence,
                "body": body,
            }
        )
print(json.dumps({"channels": channels, "metadata": metadata, "messages": messages}))
