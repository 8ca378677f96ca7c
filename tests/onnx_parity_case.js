#!/usr/bin/env node
// The data of the ONNX parity test (tests/check_onnx_export.sh):
//   node tests/onnx_parity_case.js --weights W.safetensors --out W2.safetensors --input X.safetensors --imgsz N [--seed S]
// W2: W with its deformable offset convs randomised (offsets of a pixel or two, masks spread over (0, 1): freshly
// initialised ones are zero, which would not test the offset and mask layout) and every BatchNorm given
// random statistics and affine terms (untrained ones let the activations fade). X: "input" (1,3,N,N)
// uniform in [0, 1). Fixed-seed generator, so the test is reproducible.
'use strict';
const path = require('path');
const st = require(path.join(__dirname, '..', 'benchmarks', 'safetensors.js'));

const a = {seed: 1};
for (let i = 2; i < process.argv.length; i += 2) a[process.argv[i].replace(/^--/, '')] = process.argv[i + 1];
for (const k of ['weights', 'out', 'input', 'imgsz'])
  if (!a[k]) { console.error(`onnx_parity_case.js: --${k} is required`); process.exit(2); }
let s = (Number(a.seed) * 2654435761) >>> 0 || 1;
const rand = () => {  // xorshift32, [0, 1)
  s ^= s << 13; s >>>= 0; s ^= s >>> 17; s ^= s << 5; s >>>= 0;
  return (s >>> 8) / 16777216;
};
const uniform = (lo, hi) => lo + (hi - lo) * rand();

const w = st.read(a.weights);
let changed = 0;
for (const [name, t] of Object.entries(w.tensors)) {
  const d = t.data;
  if (name.endsWith('.offset.weight')) {
    const bound = 4 / Math.sqrt(t.dims.slice(1).reduce((p, q) => p * q, 1));
    for (let i = 0; i < d.length; i++) d[i] = uniform(-bound, bound);
  } else if (name.endsWith('.offset.bias')) {
    for (let i = 0; i < d.length; i++) d[i] = uniform(-1, 1);
  } else if (name.endsWith('.bn.weight')) {
    for (let i = 0; i < d.length; i++) d[i] = uniform(0.5, 1.5);
  } else if (name.endsWith('.bn.bias')) {
    for (let i = 0; i < d.length; i++) d[i] = uniform(-0.3, 0.3);
  } else if (name.endsWith('.bn.running_mean')) {
    for (let i = 0; i < d.length; i++) d[i] = uniform(-0.2, 0.2);
  } else if (name.endsWith('.bn.running_var')) {
    for (let i = 0; i < d.length; i++) d[i] = uniform(0.5, 2);
  } else {
    continue;
  }
  changed++;
}
st.write(a.out, w.tensors, w.metadata);
const n = Number(a.imgsz), x = new Float32Array(3 * n * n);
for (let i = 0; i < x.length; i++) x[i] = rand();
st.write(a.input, {input: {dims: [1, 3, n, n], data: x}});
console.error(`onnx_parity_case.js: ${a.out} (${changed} tensors randomised), ${a.input} (1x3x${n}x${n})`);
