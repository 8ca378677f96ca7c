#!/usr/bin/env python3
"""A real image as a model input tensor, with the standard library only (tests/check_onnx_export.sh int8):
    png_input.py IMAGE.png OUT.safetensors N
The centre N x N crop of an 8-bit RGB, non-interlaced PNG (as docs/images/synth/ holds) as the tensor "input"
(1, 3, N, N), float32 RGB in [0, 1], the layout aerolite-infer --input-tensor and benchmarks/ort_bench.js read."""
import json
import struct
import sys
import zlib


def read_png(path):
    b = open(path, "rb").read()
    if b[:8] != b"\x89PNG\r\n\x1a\n":
        sys.exit(f"{path}: not a PNG")
    pos, idat, w = 8, b"", None
    while pos < len(b):
        n, kind = struct.unpack(">I4s", b[pos:pos + 8])
        data = b[pos + 8:pos + 8 + n]
        pos += 12 + n
        if kind == b"IHDR":
            w, h, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", data)
            if (depth, colour, interlace) != (8, 2, 0):
                sys.exit(f"{path}: only 8-bit RGB non-interlaced PNGs (depth {depth}, colour type {colour}, interlace {interlace})")
        elif kind == b"IDAT":
            idat += data
    raw, stride, rows, prev = zlib.decompress(idat), 3 * w, [], bytearray(3 * w)
    for y in range(h):
        f, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for i in range(stride):  # the five PNG filters, 3 bytes per pixel
            a = line[i - 3] if i >= 3 else 0
            c = prev[i - 3] if i >= 3 else 0
            p = a + prev[i] - c
            pa, pb, pc = abs(p - a), abs(p - prev[i]), abs(p - c)
            pred = [0, a, prev[i], (a + prev[i]) // 2, a if pa <= pb and pa <= pc else (prev[i] if pb <= pc else c)][f]
            line[i] = (line[i] + pred) & 255
        rows.append(line)
        prev = line
    return w, h, rows


def main():
    png, out, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
    w, h, rows = read_png(png)
    if w < n or h < n:
        sys.exit(f"{png}: {w}x{h} is smaller than {n}x{n}")
    x0, y0 = (w - n) // 2, (h - n) // 2
    vals = [rows[y0 + y][3 * (x0 + x) + ch] / 255.0 for ch in range(3) for y in range(n) for x in range(n)]
    data = struct.pack("<%df" % len(vals), *vals)
    head = json.dumps({"input": {"dtype": "F32", "shape": [1, 3, n, n], "data_offsets": [0, len(data)]}}).encode()
    head += b" " * ((8 - len(head) % 8) % 8)
    open(out, "wb").write(struct.pack("<Q", len(head)) + head + data)


if __name__ == "__main__":
    main()
