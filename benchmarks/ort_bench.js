#!/usr/bin/env node
// ONNX Runtime peer of the whole-model benchmark (benchmarks/run_model.sh): runs the ONNX file written by
// aerolite-export (the graph aerolite-infer runs) on the CPU execution provider and prints one JSON line
// with the keys of build-bench/benchmarks/aerolite-bench:
//   node benchmarks/ort_bench.js --model model.onnx [--imgsz 640] [--batch 1] [--threads 2] [--iters 5] [--warmup 1]
//   {"impl":"onnxruntime","task":"infer","imgsz":640,"batch":1,"threads":2,"ms_per_iter":...,"img_per_s":...,"peak_rss_mb":...}
// Session: intraOpNumThreads = --threads, interOpNumThreads = 1, graphOptimizationLevel 'all', sequential
// execution. Input: uniform [0, 1) from a fixed-seed generator. Timing: median of --iters runs after
// --warmup warm-up runs. peak_rss_mb: process.resourceUsage().maxRSS / 1024.
//
//   node benchmarks/ort_bench.js --model model.onnx --verify X.safetensors --compare REF.safetensors [--tol 1e-4]
//        [--tol-mean T] [--skip seg]
// (the ONNX parity tests, tests/check_onnx_export.sh) runs the tensor "input" of X once and compares every
// output with the tensor of the same name in REF (aerolite-infer --dump-raw): max and mean |ONNX Runtime - REF|
// relative to REF's range (max - min) per output, one line each and a JSON line; exit 1 when the max exceeds
// --tol or the mean --tol-mean (default: no bound), or an output is missing on either side (--skip: REF's tensors
// the model may lack) or has another shape. A tolerance is a number, or a default and per-output ones:
// "5e-3,seg=3e-2".
// onnxruntime-node comes from benchmarks/node_modules (npm install --ignore-scripts in benchmarks/), or from
// --node-modules DIR.
'use strict';
const fs = require('fs');
const path = require('path');
const safetensors = require('./safetensors.js');

function parseArgs(argv) {
  const a = {model: null, imgsz: 640, batch: 1, threads: 2, iters: 5, warmup: 1, verify: null, compare: null,
             tol: parseTol('--tol', '1e-4'), tolMean: parseTol('--tol-mean', 'Infinity'), skip: [],
             nodeModules: path.join(__dirname, 'node_modules')};
  for (let i = 0; i < argv.length; i++) {
    const k = argv[i];
    if (k === '-h' || k === '--help') {
      console.log('usage: node ort_bench.js --model M.onnx [--imgsz N] [--batch B] [--threads T] [--iters K] [--warmup W] [--node-modules DIR]\n' +
                  '       node ort_bench.js --model M.onnx --verify X.safetensors --compare REF.safetensors [--tol T] [--tol-mean T] [--skip NAME,...]');
      process.exit(0);
    }
    if (i + 1 >= argv.length) throw new Error(`missing value after ${k}`);
    const v = argv[++i];
    switch (k) {
      case '--model': a.model = v; break;
      case '--verify': a.verify = v; break;
      case '--compare': a.compare = v; break;
      case '--skip': a.skip = v.split(',').filter(Boolean); break;
      case '--node-modules': a.nodeModules = v; break;
      case '--tol': a.tol = parseTol(k, v); break;
      case '--tol-mean': a.tolMean = parseTol(k, v); break;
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
  if (!a.verify !== !a.compare) throw new Error('--verify and --compare go together');
  return a;
}

// "T" or "T,NAME=T2,...": {def: T, per: {NAME: T2}}; at(name) is the tolerance of an output.
function parseTol(option, v) {
  const t = {def: null, per: {}, at(name) { return name in this.per ? this.per[name] : this.def; }};
  for (const part of v.split(',')) {
    const [name, num] = part.includes('=') ? part.split('=') : [null, part];
    const x = Number(num);
    if (!(x >= 0)) throw new Error(`bad value for ${option}: ${v}`);
    if (name === null) t.def = x;
    else t.per[name] = x;
  }
  if (t.def === null) throw new Error(`bad value for ${option}: ${v} (no default tolerance)`);
  return t;
}

function loadOrt(nodeModules) {
  const dir = path.join(path.resolve(nodeModules), 'onnxruntime-node');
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

// --verify: one run on X's "input", every output compared with REF's tensor of the same name.
async function verify(ort, version, session, a) {
  const x = safetensors.read(a.verify).tensors.input;
  if (!x) throw new Error(`${a.verify}: no tensor "input"`);
  const ref = safetensors.read(a.compare).tensors;
  const r = await session.run({[session.inputNames[0]]: new ort.Tensor('float32', x.data, x.dims)});
  const outputs = {};
  let bad = 0;
  for (const name of new Set([...session.outputNames, ...Object.keys(ref)])) {
    const got = r[name], want = ref[name];
    if (!got && a.skip.includes(name)) continue;  // a reference output the model leaves out on purpose
    if (!got || !want) {
      console.error(`${name}: only in ${got ? 'the ONNX model' : a.compare}`);
      bad++;
      continue;
    }
    if (got.dims.join('x') !== want.dims.join('x')) {
      console.error(`${name}: ONNX Runtime ${got.dims.join('x')}, ${a.compare} ${want.dims.join('x')}`);
      bad++;
      continue;
    }
    let err = 0, sum = 0, lo = Infinity, hi = -Infinity;
    for (let i = 0; i < want.data.length; i++) {
      const d = Math.abs(got.data[i] - want.data[i]);
      err = d > err || Number.isNaN(d) ? d : err;
      sum += d;
      lo = Math.min(lo, want.data[i]);
      hi = Math.max(hi, want.data[i]);
    }
    const range = hi - lo, relOf = (e) => (range > 0 ? e / range : (e === 0 ? 0 : Infinity));
    const rel = relOf(err), relMean = relOf(sum / want.data.length);
    const tol = a.tol.at(name), tolMean = a.tolMean.at(name);
    const ok = rel <= tol && relMean <= tolMean;  // false for NaN
    if (!ok) bad++;
    const mean = Number.isFinite(tolMean)
      ? `, mean ${relMean.toExponential(3)} ${relMean <= tolMean ? '<=' : '>'} ${tolMean}` : '';
    console.error(`${name} ${want.dims.join('x')}: max |ONNX Runtime - reference| ${err.toExponential(3)}, ` +
                  `reference range ${range.toPrecision(4)}, relative ${rel.toExponential(3)} ${rel <= tol ? '<=' : '>'} ${tol}${mean}`);
    outputs[name] = {dims: want.dims, max_abs_err: err, range, rel_err: rel, mean_rel_err: relMean};
  }
  console.log(JSON.stringify({impl: 'onnxruntime', ort: version, tol: a.tol.def, tol_per_output: a.tol.per, ok: bad === 0, outputs}));
  return bad === 0 ? 0 : 1;
}

async function main() {
  const a = parseArgs(process.argv.slice(2));
  const {ort, version} = loadOrt(a.nodeModules);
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
  if (a.verify) {
    process.exitCode = await verify(ort, version, session, a);
    return;
  }
  const dims = [a.batch, 3, a.imgsz, a.imgsz];
  const x = new ort.Tensor('float32', randomInput(dims.reduce((p, q) => p * q, 1), 12345), dims);
  const feeds = {[session.inputNames[0]]: x};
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
