#!/usr/bin/env node
// ONNX Runtime peer of the whole-model benchmark (benchmarks/run_model.sh): runs the ONNX file written by
// benchmarks/model_onnx_export.py on the CPU execution provider and prints one JSON line with the keys of
// build-bench/benchmarks/aerolite-bench:
//   node benchmarks/ort_bench.js --model model.onnx [--imgsz 640] [--batch 1] [--threads 2] [--iters 5] [--warmup 1]
//   {"impl":"onnxruntime","task":"infer","imgsz":640,"batch":1,"threads":2,"ms_per_iter":...,"img_per_s":...,"peak_rss_mb":...}
// Session: intraOpNumThreads = --threads, interOpNumThreads = 1, graphOptimizationLevel 'all', sequential
// execution. Input: uniform [0, 1) from a fixed-seed generator. Timing: median of --iters runs after
// --warmup warm-up runs. peak_rss_mb: process.resourceUsage().maxRSS / 1024.
//
//   node benchmarks/ort_bench.js --model model.onnx --verify DIR [--imgsz N]
// (used by model_onnx_export.py) runs DIR/images.bin (float32, 1x3xNxN) once and writes each output to
// DIR/<name>.bin, printing {"outputs":{name:{"file","dims"}}}.
// onnxruntime-node comes from benchmarks/node_modules (npm install --ignore-scripts in benchmarks/).
'use strict';
const fs = require('fs');
const path = require('path');

function parseArgs(argv) {
  const a = {model: null, imgsz: 640, batch: 1, threads: 2, iters: 5, warmup: 1, verify: null};
  for (let i = 0; i < argv.length; i++) {
    const k = argv[i];
    if (k === '-h' || k === '--help') {
      console.log('usage: node ort_bench.js --model M.onnx [--imgsz N] [--batch B] [--threads T] [--iters K] [--warmup W] [--verify DIR]');
      process.exit(0);
    }
    if (i + 1 >= argv.length) throw new Error(`missing value after ${k}`);
    const v = argv[++i];
    switch (k) {
      case '--model': a.model = v; break;
      case '--verify': a.verify = v; break;
      case '--imgsz': case '--batch': case '--threads': case '--iters': case '--warmup': {
        const n = Number.parseInt(v, 10);
        if (!Number.isFinite(n) || n < 0) throw new Error(`bad value for ${k}: ${v}`);
        a[k.slice(2)] = n;
        break;
      }
      default: throw new Error(`unknown option ${k}`);
    }
  }
  if (!a.model) throw new Error('--model is required');
  if (a.iters < 1) throw new Error('--iters must be >= 1');
  return a;
}

function loadOrt() {
  const dir = path.join(__dirname, 'node_modules', 'onnxruntime-node');
  try {
    const ort = require(dir);
    const version = JSON.parse(fs.readFileSync(path.join(dir, 'package.json'), 'utf8')).version;
    return {ort, version};
  } catch (e) {
    throw new Error(`onnxruntime-node not usable from ${dir} (run: cd benchmarks && npm install --ignore-scripts): ${e.message}`);
  }
}

function median(xs) {
  const s = [...xs].sort((p, q) => p - q);
  const n = s.length;
  return n % 2 ? s[(n - 1) / 2] : 0.5 * (s[n / 2 - 1] + s[n / 2]);
}

function randomInput(n, seed) {
  const x = new Float32Array(n);
  let s = seed >>> 0;
  for (let i = 0; i < n; i++) {  // xorshift32
    s ^= s << 13; s >>>= 0; s ^= s >>> 17; s ^= s << 5; s >>>= 0;
    x[i] = (s >>> 8) / 16777216;
  }
  return x;
}

async function main() {
  const a = parseArgs(process.argv.slice(2));
  const {ort, version} = loadOrt();
  const opts = {
    executionProviders: ['cpu'],
    intraOpNumThreads: a.threads,
    interOpNumThreads: 1,
    graphOptimizationLevel: 'all',
    executionMode: 'sequential',
  };
  const t0 = process.hrtime.bigint();
  const session = await ort.InferenceSession.create(a.model, opts);
  const loadMs = Number(process.hrtime.bigint() - t0) / 1e6;
  const inName = session.inputNames[0];
  if (a.verify) {
    const buf = fs.readFileSync(path.join(a.verify, 'images.bin'));
    const x = new Float32Array(buf.buffer, buf.byteOffset, buf.length / 4);
    const side = Math.round(Math.sqrt(x.length / 3));
    const r = await session.run({[inName]: new ort.Tensor('float32', x, [1, 3, side, side])});
    const outputs = {};
    for (const name of session.outputNames) {
      const t = r[name];
      const file = `${name}.bin`;
      fs.writeFileSync(path.join(a.verify, file), Buffer.from(t.data.buffer, t.data.byteOffset, t.data.byteLength));
      outputs[name] = {file, dims: t.dims};
    }
    console.log(JSON.stringify({impl: 'onnxruntime', ort: version, outputs}));
    return;
  }
  const dims = [a.batch, 3, a.imgsz, a.imgsz];
  const x = new ort.Tensor('float32', randomInput(dims.reduce((p, q) => p * q, 1), 12345), dims);
  const feeds = {[inName]: x};
  for (let i = 0; i < a.warmup; i++) await session.run(feeds);
  const times = [];
  for (let i = 0; i < a.iters; i++) {
    const s = process.hrtime.bigint();
    await session.run(feeds);
    times.push(Number(process.hrtime.bigint() - s) / 1e6);
    process.stderr.write(`iter ${i}: ${times[i].toFixed(1)} ms\n`);
  }
  const ms = median(times);
  console.log(JSON.stringify({
    impl: 'onnxruntime', task: 'infer', imgsz: a.imgsz, batch: a.batch, threads: a.threads,
    ms_per_iter: +ms.toFixed(2), img_per_s: +(a.batch * 1000 / ms).toFixed(3),
    peak_rss_mb: Math.round(process.resourceUsage().maxRSS / 1024),
    iters: a.iters, warmup: a.warmup, session_ms: +loadMs.toFixed(0), ort: version, node: process.version,
  }));
}

main().catch((e) => {
  console.error(`ort_bench.js: ${e.message}`);
  process.exit(1);
});
