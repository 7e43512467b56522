// A Foxglove WebSocket client (Foxglove's own @foxglove/ws-protocol over `ws`) for the
// live view's tests: node live_client.js URL SECONDS MODE TOPIC...
// MODE "read" subscribes to TOPICs and prints, as JSON, per topic the messages received,
// their log times and message timestamps (ns) in order, and one decoded message.
// MODE "stall" subscribes to every advertised topic and then stops reading the socket.
// It prints at SECONDS, or earlier on SIGTERM (a test that knows when the run ended).
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const [url, seconds, mode, ...topics] = process.argv.slice(2);
// The SDK's server speaks the ws-protocol spec as "foxglove.sdk.v1" (the protocol's name
// since the SDK; this client names it "foxglove.websocket.v1"): offer both.
const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const bySubscription = new Map();
const seen = {};
const decoder = new TextDecoder();

client.on("error", (e) => {
  console.error(`client error: ${e}`);
});
client.on("advertise", (channels) => {
  for (const ch of channels) {
    if (mode === "stall" || topics.includes(ch.topic)) {
      const id = client.subscribe(ch.id);
      bySubscription.set(id, ch.topic);
      seen[ch.topic] = { schema: ch.schemaName, encoding: ch.encoding, log_ns: [], stamp_ns: [], sample: null, sources: [] };
    }
  }
  if (mode === "stall") {
    // Stop reading: the server's writes to this client back up from here on.
    setTimeout(() => ws._socket.pause(), 200);
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const topic = bySubscription.get(subscriptionId);
  const s = seen[topic];
  if (!s) return;
  const msg = JSON.parse(decoder.decode(data));
  s.log_ns.push(timestamp.toString());
  if (msg.timestamp) {
    s.stamp_ns.push((BigInt(msg.timestamp.sec) * 1000000000n + BigInt(msg.timestamp.nsec)).toString());
  }
  // Every `source` a status message named, in order of first appearance.
  if (typeof msg.source === "string" && !s.sources.includes(msg.source)) s.sources.push(msg.source);
  if (s.sample === null) {
    // An image's data is long base64; a robot description's (`std_msgs/String`) is kept.
    if (typeof msg.data === "string" && typeof msg.format === "string") msg.data = `${msg.data.length} base64 chars`;
    s.sample = msg;
  }
});
const report = () => {
  console.log(JSON.stringify(seen));
  process.exit(0);
};
process.on("SIGTERM", report);
setTimeout(report, Number(seconds) * 1000);
