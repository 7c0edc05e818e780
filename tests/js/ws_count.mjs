// Soak client: connect to a Foxglove WebSocket server with @foxglove/ws-protocol, subscribe to
// /puncture/sample and /puncture/bridge, decode every message, count seqs per run (seq going
// back starts a run), keep the last bridge status. Reconnects every 200 ms while the server is
// not up. Prints one JSON object on SIGTERM or timeout.
// Prints "subscribed" and, every 5000 samples, "progress N" on stderr.
// Usage: node ws_count.mjs URL TIMEOUT_MS [STALL_AFTER]
//   STALL_AFTER: after this many samples, stop reading the socket for good (a client that hangs).
import wsProtocol from "@foxglove/ws-protocol";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const [url, timeoutMs, stallAfter] = process.argv.slice(2);
const out = { messages: 0, runs: [], connects: 0, stalled: false, bridge: null, error: null };
let run = null;
let last = null;
let done = false;

function finish() {
  if (done) return;
  done = true;
  process.stdout.write(JSON.stringify(out), () => process.exit(0));
}
process.on("SIGTERM", finish);
setTimeout(finish, Number(timeoutMs));

function connect() {
  if (done) return;
  const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
  ws.on("error", () => {});
  ws.on("close", () => setTimeout(connect, 200));
  ws.on("open", () => { out.connects += 1; });
  const client = new FoxgloveClient({ ws });
  const subs = new Map();
  client.on("advertise", (channels) => {
    for (const ch of channels) {
      if (ch.topic === "/puncture/bridge") {
        const dec = new TextDecoder();
        subs.set(client.subscribe(ch.id), { readMessage: (d) => ({ bridge: JSON.parse(dec.decode(d)) }) });
        continue;
      }
      if (ch.topic !== "/puncture/sample") continue;
      const reader = new MessageReader(parse(ch.schema, { ros2: true }));
      subs.set(client.subscribe(ch.id), reader);
      process.stderr.write("subscribed\n");
    }
  });
  client.on("message", ({ subscriptionId, data }) => {
    const reader = subs.get(subscriptionId);
    if (!reader) return;
    const m = reader.readMessage(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
    if (m.bridge) { out.bridge = m.bridge; return; }
    const seq = Number(m.seq);
    out.messages += 1;
    if (run === null || (last !== null && seq < last)) {
      run = { first: seq, last: seq, count: 0, gaps: 0, lost: 0 };
      out.runs.push(run);
    } else if (seq !== last + 1) {
      run.gaps += 1;
      run.lost += Math.max(0, seq - last - 1);
    }
    run.count += 1;
    run.last = seq;
    last = seq;
    if (out.messages % 5000 === 0) process.stderr.write(`progress ${out.messages}\n`);
    if (stallAfter && !out.stalled && out.messages >= Number(stallAfter)) {
      out.stalled = true;
      ws._socket.pause(); // read nothing more: the kernel buffers fill, then the bridge's queue
      process.stderr.write("stalled\n");
    }
  });
}
connect();
