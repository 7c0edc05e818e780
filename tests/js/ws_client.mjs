// Connect to a Foxglove WebSocket server with the official client, @foxglove/ws-protocol,
// subscribe to every channel, decode /puncture/sample with the Foxglove app's ROS 2
// decoders and JSON channels with JSON.parse. Prints one JSON object and exits.
// Usage: node ws_client.mjs URL SUBPROTOCOL MIN_SAMPLES TIMEOUT_MS
//   SUBPROTOCOL: "legacy" = FoxgloveClient.SUPPORTED_SUBPROTOCOL (foxglove.websocket.v1),
//                or a literal name such as foxglove.sdk.v1
import wsProtocol from "@foxglove/ws-protocol";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const [url, proto, minSamples, timeoutMs] = process.argv.slice(2);
const subprotocol = proto === "legacy" ? FoxgloveClient.SUPPORTED_SUBPROTOCOL : proto;
const out = { subprotocol, negotiated: null, serverInfo: null, channels: [], counts: {}, samples: [], status: [], events: [], bridge: [], error: null };
const ws = new WebSocket(url, [subprotocol]);
ws.on("unexpected-response", (_req, res) => { out.error = `HTTP ${res.statusCode}`; finish(1); });
ws.on("open", () => { out.negotiated = ws.protocol; });
const client = new FoxgloveClient({ ws });
const subs = new Map();
const plain = (v) => (typeof v === "bigint" ? Number(v) : Number.isNaN(v) ? null : v);

let finished = false;
function finish(code) {
  if (finished) return;
  finished = true;
  try { client.close(); } catch {}
  process.stdout.write(JSON.stringify(out), () => process.exit(code)); // exit once the pipe took it all
}
setTimeout(() => { out.error ??= "timeout"; finish(2); }, Number(timeoutMs));
client.on("error", (e) => { out.error = String(e?.message ?? e); });
client.on("serverInfo", (info) => { out.serverInfo = { name: info.name, capabilities: info.capabilities }; });
client.on("advertise", (channels) => {
  for (const ch of channels) {
    out.channels.push({ topic: ch.topic, encoding: ch.encoding, schemaName: ch.schemaName, schemaEncoding: ch.schemaEncoding });
    let decode;
    if (ch.encoding === "cdr" && ch.schemaEncoding === "ros2msg") {
      const reader = new MessageReader(parse(ch.schema, { ros2: true }));
      decode = (data) => reader.readMessage(data);
    } else if (ch.encoding === "json") {
      JSON.parse(ch.schema); // the JSON Schema must itself be JSON
      decode = (data) => JSON.parse(new TextDecoder().decode(data));
    } else {
      throw new Error(`unexpected channel ${ch.topic} ${ch.encoding}/${ch.schemaEncoding}`);
    }
    subs.set(client.subscribe(ch.id), { topic: ch.topic, decode });
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const sub = subs.get(subscriptionId);
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  const m = sub.decode(bytes);
  out.counts[sub.topic] = (out.counts[sub.topic] ?? 0) + 1;
  if (sub.topic === "/puncture/sample") {
    out.samples.push(Object.fromEntries(Object.entries(m).map(([k, v]) => [k, plain(v)])));
    if (out.samples.length >= Number(minSamples) && out.status.length > 0 && out.events.length > 0) finish(0);
  } else if (sub.topic === "/puncture/status") {
    out.status.push(m);
  } else if (sub.topic === "/puncture/bridge") {
    out.bridge.push(m);
  } else {
    out.events.push(Object.fromEntries(Object.entries(m).map(([k, v]) => [k, plain(v)])));
  }
});
