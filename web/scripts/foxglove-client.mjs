// Foxglove's own WebSocket protocol client (@foxglove/ws-protocol, over the ws package) on the
// live bridge: `node scripts/foxglove-client.mjs ws://HOST:PORT TOPIC SECONDS` connects with
// the protocol's subprotocol, waits for the advertisements, subscribes to TOPIC, and prints
// as JSON what it got in SECONDS: the server info, the channels, the subscribed channel's
// messages (count, receive times, the first decoded). tests/integration/test_foxglove_bridge.py
// runs it.
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const [url, topic, seconds] = process.argv.slice(2);
const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const decoder = new TextDecoder();
const out = { subprotocol: null, serverInfo: null, channels: [], messages: 0, times_ms: [],
  first: null, undecodable: 0, status: [] };
let subscription = null;
let subscribedAt = null;
const done = () => {
  out.window_s = subscribedAt === null ? 0 : (performance.now() - subscribedAt) / 1000;
  console.log(JSON.stringify(out));
  client.close();
  process.exit(0);
};
client.on("open", () => { out.subprotocol = ws.protocol; });
client.on("error", (err) => { console.error(String(err)); process.exit(2); });
client.on("serverInfo", (info) => { out.serverInfo = info; });
client.on("status", (s) => out.status.push(s));
client.on("advertise", (channels) => {
  out.channels.push(...channels);
  const channel = channels.find((c) => c.topic === topic);
  if (channel && subscription === null) {
    subscription = client.subscribe(channel.id);
    subscribedAt = performance.now();
    setTimeout(done, Number(seconds) * 1000);
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  if (subscriptionId !== subscription) return;
  out.messages += 1;
  out.times_ms.push(performance.now() - subscribedAt);
  try {
    const msg = JSON.parse(decoder.decode(data));
    if (out.first === null) out.first = { timestamp: String(timestamp), msg };
  } catch {
    out.undecodable += 1;
  }
});
setTimeout(() => { if (subscription === null) { console.error("no channel " + topic); process.exit(3); } }, 10000);
