// Reads and writes safetensors files (F32 tensors; the metadata kept) for ort_bench.js --verify: the input
// tensor and aerolite-infer --dump-raw's outputs of the ONNX parity test (tests/check_onnx_export.sh).
'use strict';
const fs = require('fs');

// {tensors: {name: {dims, data: Float32Array}}, metadata: {...}}
function read(file) {
  const buf = fs.readFileSync(file);
  const n = Number(buf.readBigUInt64LE(0));
  const header = JSON.parse(buf.subarray(8, 8 + n).toString('utf8'));
  const base = 8 + n, tensors = {};
  for (const [name, t] of Object.entries(header)) {
    if (name === '__metadata__') continue;
    if (t.dtype !== 'F32') throw new Error(`${file}: tensor ${name} is ${t.dtype}, only F32 is read here`);
    const [a, b] = t.data_offsets;
    const bytes = Uint8Array.prototype.slice.call(buf, base + a, base + b);  // a copy, 4-byte aligned
    tensors[name] = {dims: t.shape, data: new Float32Array(bytes.buffer, 0, (b - a) / 4)};
  }
  return {tensors, metadata: header.__metadata__ || {}};
}

function write(file, tensors, metadata = {}) {
  const header = {};
  if (Object.keys(metadata).length) header.__metadata__ = metadata;
  let off = 0;
  const names = Object.keys(tensors).sort();
  for (const name of names) {
    const t = tensors[name];
    header[name] = {dtype: 'F32', shape: t.dims, data_offsets: [off, off + t.data.byteLength]};
    off += t.data.byteLength;
  }
  let json = JSON.stringify(header);
  json += ' '.repeat((8 - (json.length % 8)) % 8);
  const head = Buffer.alloc(8);
  head.writeBigUInt64LE(BigInt(Buffer.byteLength(json)));
  const parts = [head, Buffer.from(json, 'utf8')];
  for (const name of names) {
    const d = tensors[name].data;
    parts.push(Buffer.from(d.buffer, d.byteOffset, d.byteLength));
  }
  fs.writeFileSync(file, Buffer.concat(parts));
}

module.exports = {read, write};
