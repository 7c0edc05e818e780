// Decode every message of an MCAP recording the way the Foxglove app does:
// @mcap/core's indexed reader, @foxglove/rosmsg's ROS 2 .msg parser and
// @foxglove/rosmsg2-serialization's CDR MessageReader. Prints one JSON object:
// {"profile", "counts": {topic: n}, "schemas": {name: encoding},
//  "sample": {field: [values...]}, "events": [{...}]}
// Usage: node decode_mcap.mjs FILE
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import { decompress as zstdDecompress } from "fzstd";

const file = await open(process.argv[2], "r");
const size = (await file.stat()).size;
const readable = {
  size: async () => BigInt(size),
  read: async (offset, length) => {
    const buf = new Uint8Array(Number(length));
    await file.read(buf, 0, Number(length), Number(offset));
    return buf;
  },
};
const reader = await McapIndexedReader.Initialize({
  readable,
  decompressHandlers: { zstd: (data, n) => zstdDecompress(data, new Uint8Array(Number(n))) },
});
const readers = new Map();
const schemas = {};
for (const [id, ch] of reader.channelsById) {
  const schema = reader.schemasById.get(ch.schemaId);
  schemas[schema.name] = schema.encoding;
  if (schema.encoding !== "ros2msg" || ch.messageEncoding !== "cdr") {
    throw new Error(`${ch.topic}: ${schema.encoding}/${ch.messageEncoding} is not ros2msg/cdr`);
  }
  const defs = parse(new TextDecoder().decode(schema.data), { ros2: true });
  readers.set(id, { topic: ch.topic, reader: new MessageReader(defs) });
}
const counts = {};
const sample = {};
const events = [];
const plain = (v) => (typeof v === "bigint" ? Number(v) : Number.isNaN(v) ? null : v);
for await (const msg of reader.readMessages()) {
  const r = readers.get(msg.channelId);
  const m = r.reader.readMessage(msg.data);
  counts[r.topic] = (counts[r.topic] ?? 0) + 1;
  if (r.topic === "/puncture/sample") {
    for (const [k, v] of Object.entries(m)) (sample[k] ??= []).push(plain(v));
  } else {
    events.push({ t_ns: plain(m.t_ns), seq: plain(m.seq), kind: m.kind, detail: JSON.parse(m.detail_json) });
  }
}
await file.close();
process.stdout.write(JSON.stringify({ profile: reader.header.profile, counts, schemas, sample, events }));
