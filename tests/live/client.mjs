// Reads armrl's live view with the Foxglove WebSocket protocol's reference client
// (@foxglove/ws-protocol), decoding each message with the schema its channel advertises, as
// Foxglove does: protobuf channels through the advertised FileDescriptorSet (protobufjs),
// JSON channels as JSON. Prints one JSON line per event to stdout:
//   {"serverInfo": {...}}                       the server's serverInfo
//   {"advertised": [{"topic", "encoding", "schemaName"}, ...]}
//   {"topic", "schemaName", "decoded": {...}}   the first message of each subscribed topic
//   {"status": {...}}                           a status message
//   {"closed": code}                            the server closed the connection
//   {"done": true}                              every --want topic decoded
// Usage: node client.mjs ws://HOST:PORT [--want /tf,/episode] [--timeout-s 120]
//        [--slow]     subscribe to every channel, then never read (the socket paused)
//        [--garbage]  send text that is not JSON once served, and wait to be disconnected
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

const { FoxgloveClient } = wsProtocol;

const args = process.argv.slice(2);
const url = args[0];
const opt = (name, dflt) => {
  const i = args.indexOf(name);
  return i >= 0 ? args[i + 1] : dflt;
};
const want = new Set(opt("--want", "/tf,/episode").split(",").filter((t) => t));
const timeoutS = Number(opt("--timeout-s", "120"));
const slow = args.includes("--slow");
const garbage = args.includes("--garbage");

const say = (o) => process.stdout.write(JSON.stringify(o) + "\n");
const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const decoders = new Map(); // subscription id -> {topic, schemaName, decode}
const seen = new Set();

function decoderFor(channel) {
  if (channel.encoding === "json") {
    const text = new TextDecoder();
    return (data) => JSON.parse(text.decode(data));
  }
  if (channel.encoding === "protobuf") {
    const bytes = Buffer.from(channel.schema, "base64");
    const root = protobuf.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(bytes));
    const type = root.lookupType(channel.schemaName);
    return (data) =>
      type.toObject(type.decode(data), { longs: Number, enums: String, defaults: true });
  }
  throw new Error(`no decoder for encoding ${channel.encoding} (${channel.topic})`);
}

// A short summary of a decoded message: the fields a test checks.
function summary(topic, m) {
  if (m.transforms) {
    return {
      transforms: m.transforms.length,
      children: m.transforms.map((t) => t.child_frame_id),
      first: m.transforms[0],
    };
  }
  if (m.entities) return { entities: m.entities.length };
  if (m.joints) return { joints: m.joints.length };
  if (m.data && m.width) return { width: m.width, height: m.height, encoding: m.encoding };
  return m;
}

client.on("serverInfo", (info) => {
  say({ serverInfo: info });
  if (garbage) ws.send("this is not the Foxglove WebSocket protocol");
});
client.on("status", (s) => say({ status: s }));
client.on("error", (e) => say({ error: String(e && e.message ? e.message : e) }));
client.on("advertise", (channels) => {
  say({
    advertised: channels.map((c) => ({
      topic: c.topic,
      encoding: c.encoding,
      schemaName: c.schemaName,
    })),
  });
  for (const c of channels) {
    if (!slow && !want.has(c.topic)) continue;
    const id = client.subscribe(c.id);
    decoders.set(id, { topic: c.topic, schemaName: c.schemaName, decode: decoderFor(c) });
  }
  if (slow) {
    // Subscribed to everything; from now on nothing is read.
    setTimeout(() => ws._socket.pause(), 100);
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const d = decoders.get(subscriptionId);
  if (!d || seen.has(d.topic)) return;
  seen.add(d.topic);
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  say({ topic: d.topic, schemaName: d.schemaName, decoded: summary(d.topic, d.decode(bytes)) });
  if (!slow && [...want].every((t) => seen.has(t))) {
    say({ done: true });
    client.close();
    process.exit(0);
  }
});
client.on("close", (event) => {
  say({ closed: event.code });
  process.exit(garbage ? 0 : 3);
});
setTimeout(() => {
  say({ timeout: timeoutS, seen: [...seen] });
  process.exit(slow ? 0 : 2);
}, timeoutS * 1000);
