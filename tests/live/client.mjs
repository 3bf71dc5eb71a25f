// A Foxglove WebSocket client no one here wrote (@foxglove/ws-protocol), for tests/test_live.py.
//
//   node client.mjs --url ws://127.0.0.1:8765 --out FILE.json [--delay S] [--stall] [--timeout S]
//
// Connects (after --delay s, retrying until the server is up) offering the Foxglove SDK's subprotocol, subscribes to every
// channel advertised, and decodes every message as JSON. --stall: subscribes, then never reads
// again (its socket paused). Ends when the server closes or after --timeout s, and writes
// FILE.json: the channels advertised (topic, encoding, schema name, schema), the count of
// messages per topic, every /hil/cycle, /hil/plant_step, /hil/health, /hil/events and /hil/summary message
// (with its logTime in ns as a string), the first frames, and any decoding errors.
import { writeFileSync } from "node:fs";
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const SUBPROTOCOL = "foxglove.sdk.v1";
const KEPT = new Set(["/hil/cycle", "/hil/health", "/hil/events", "/hil/summary", "/hil/fault_truth", "/hil/plant_step"]);

const args = { delay: 0, timeout: 60, stall: false };
for (let i = 2; i < process.argv.length; i++) {
  const a = process.argv[i];
  if (a === "--stall") args.stall = true;
  else args[a.replace(/^--/, "")] = process.argv[++i];
}
const delay = Number(args.delay) * 1000;
const started = Date.now();
const out = {
  subprotocol: null, connectedAfterMs: null, serverInfo: null, channels: [], counts: {}, messages: {},
  frames: [], errors: [], closed: null,
};
const topics = new Map(); // subscription id -> topic
const decoder = new TextDecoder();
let done = false;

function finish(why) {
  if (done) return;
  done = true;
  out.closed = why;
  writeFileSync(args.out, JSON.stringify(out));
  process.exit(0);
}

function connect() {
  const ws = new WebSocket(args.url, [SUBPROTOCOL]);
  let opened = false;
  const client = new FoxgloveClient({ ws });
  client.on("open", () => {
    opened = true;
    out.subprotocol = ws.protocol;
    out.connectedAfterMs = Date.now() - started;
  });
  client.on("serverInfo", (info) => { out.serverInfo = { name: info.name, capabilities: info.capabilities }; });
  client.on("advertise", (channels) => {
    for (const ch of channels) {
      out.channels.push({ id: ch.id, topic: ch.topic, encoding: ch.encoding, schemaName: ch.schemaName,
        schemaEncoding: ch.schemaEncoding, schema: ch.schema });
      topics.set(client.subscribe(ch.id), ch.topic);
    }
    if (args.stall) setTimeout(() => ws._socket && ws._socket.pause(), 50); // never read again
  });
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const topic = topics.get(subscriptionId) ?? `?${subscriptionId}`;
    out.counts[topic] = (out.counts[topic] ?? 0) + 1;
    let rec;
    try {
      rec = JSON.parse(decoder.decode(data));
    } catch (e) {
      out.errors.push(`${topic}: ${e}`);
      return;
    }
    if (topic === "/hil/cycle" && out.counts[topic] === 1) console.log(`first-cycle ${rec.t}`);
    if (KEPT.has(topic)) (out.messages[topic] ??= []).push({ logTime: timestamp.toString(), data: rec });
    else if (out.frames.length < 50) out.frames.push({ topic, data: rec });
  });
  client.on("error", (e) => { if (opened) out.errors.push(`error: ${e && e.message ? e.message : e}`); });
  // Not up yet (the run is still starting): try again; once connected, the server's close ends it.
  client.on("close", () => (opened ? finish("server") : setTimeout(connect, 100)));
}
setTimeout(connect, delay);
setTimeout(() => finish("timeout"), Number(args.timeout) * 1000);
process.on("SIGTERM", () => finish("sigterm"));
