// The reference TypeScript MCAP reader (@mcap/core, with @mcap/support's decompressors) on
// a recording: `node scripts/read-mcap.mjs FILE` prints, as JSON, the profile, the schemas
// by name with their encodings, and per topic the messages read, the ones whose JSON did
// not parse, and the first message decoded. tests/integration/test_recording_foxglove.py
// runs it on a live recording.
import { open, readFile } from "node:fs/promises";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";

const path = process.argv[2];
const handle = await open(path, "r");
const size = BigInt((await handle.stat()).size);
const readable = {
  size: async () => size,
  read: async (offset, length) => {
    const buf = new Uint8Array(Number(length));
    const { bytesRead } = await handle.read(buf, 0, Number(length), Number(offset));
    if (bytesRead !== Number(length)) throw new Error(`short read at ${offset}`);
    return buf;
  },
};
const decompressHandlers = await loadDecompressHandlers();
const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
const decoder = new TextDecoder("utf-8", { fatal: true });
const out = {
  profile: reader.header.profile,
  library: reader.header.library,
  schemas: {},
  topics: {},
};
for (const schema of reader.schemasById.values()) {
  out.schemas[schema.name] = { encoding: schema.encoding, bytes: schema.data.byteLength };
}
for (const channel of reader.channelsById.values()) {
  const schema = reader.schemasById.get(channel.schemaId);
  out.topics[channel.topic] = {
    schema: schema?.name,
    message_encoding: channel.messageEncoding,
    messages: 0,
    undecodable: 0,
    first: null,
  };
}
let last = -1n;
let ordered = true;
for await (const message of reader.readMessages()) {
  const channel = reader.channelsById.get(message.channelId);
  const topic = out.topics[channel.topic];
  topic.messages += 1;
  if (message.logTime < last) ordered = false;
  last = message.logTime;
  try {
    const data = JSON.parse(decoder.decode(message.data));
    if (topic.first === null) topic.first = data;
  } catch {
    topic.undecodable += 1;
  }
}
out.log_time_ordered = ordered;
// and the same file as a stream, record by record, as a reader of a file being written would
const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
stream.append(new Uint8Array(await readFile(path)));
let records = 0;
let streamed = 0;
for (let rec; (rec = stream.nextRecord()); ) {
  records += 1;
  if (rec.type === "Message") streamed += 1;
}
out.stream = { records, messages: streamed, done: stream.done() };
await handle.close();
console.log(JSON.stringify(out));
