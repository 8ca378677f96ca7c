// im2col / col2im for conv2d (internal header).
//   im (C,H,W) -> col (C*KH*KW, OH*OW), row r = (c*KH + kh)*KW + kw; zero padding.
// ld: the column matrix's leading dimension (default OH*OW), larger when several images' columns
// lie side by side in one matrix (the batched small-output paths).
#pragma once

#include <algorithm>
#include <cstdint>
#include <type_traits>
#ifdef __SSE2__
#include <emmintrin.h>
#endif

#include "nn/kernels.h"
#include "tiling.h"

namespace nn::kernels {

template <class T>
void im2col(Context& ctx, const T* im, int64_t C, int64_t H, int64_t W, int64_t KH, int64_t KW,
            const Conv2dParams& p, int64_t OH, int64_t OW, T* col, int64_t ld = -1) {
  const int64_t rows = C * KH * KW;
  if (ld < 0) ld = OH * OW;
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (rows * OH * OW > tiling::kCopyParallelMin)
  for (int64_t r = 0; r < rows; ++r) {
    const int64_t kw = r % KW, kh = (r / KW) % KH, c = r / (KH * KW);
    const T* plane = im + c * H * W;
    T* out = col + r * ld;
    for (int64_t oh = 0; oh < OH; ++oh) {
      const int64_t ih = oh * p.stride[0] - p.padding[0] + kh * p.dilation[0];
      T* orow = out + oh * OW;
      if (ih < 0 || ih >= H) {
        for (int64_t ow = 0; ow < OW; ++ow) orow[ow] = T(0);
        continue;
      }
      const T* irow = plane + ih * W;
      const int64_t off = kw * p.dilation[1] - p.padding[1], st = p.stride[1];
      // ow with 0 <= ow*st + off < W form one run [lo, hi): zeros, a copy (strided or not), zeros.
      const int64_t lo = std::min<int64_t>(OW, off >= 0 ? 0 : (-off + st - 1) / st);
      const int64_t hi = std::max<int64_t>(lo, W - 1 - off < 0 ? 0 : std::min<int64_t>(OW, (W - 1 - off) / st + 1));
      for (int64_t ow = 0; ow < lo; ++ow) orow[ow] = T(0);
      if (st == 1) {
        std::copy(irow + lo + off, irow + hi + off, orow + lo);
      } else {
        for (int64_t ow = lo; ow < hi; ++ow) orow[ow] = irow[ow * st + off];
      }
      for (int64_t ow = hi; ow < OW; ++ow) orow[ow] = T(0);
    }
  }
}

// out[i] = in[i * st] for i < n: the strided rows of im2col. Bytes at stride 2 (the int8 path's stem
// and stride-2 convs) take 16 at a time, the even bytes of 32 (SSE2, baseline x86-64), while the 32
// bytes lie within the n values read (in[2 (n - 1)] is the last).
template <class T>
inline void strided_copy(const T* in, int64_t st, int64_t n, T* out) {
  int64_t i = 0;
#ifdef __SSE2__
  if constexpr (std::is_same_v<T, uint8_t>) {
    if (st == 2) {
      const __m128i even = _mm_set1_epi16(0x00FF);
      for (; 2 * i + 31 <= 2 * (n - 1); i += 16) {
        const __m128i lo = _mm_and_si128(_mm_loadu_si128(reinterpret_cast<const __m128i*>(in + 2 * i)), even);
        const __m128i hi = _mm_and_si128(_mm_loadu_si128(reinterpret_cast<const __m128i*>(in + 2 * i + 16)), even);
        _mm_storeu_si128(reinterpret_cast<__m128i*>(out + i), _mm_packus_epi16(lo, hi));
      }
    }
  }
#endif
  for (; i < n; ++i) out[i] = in[i * st];
}

// Columns [n0, n0+nt) of im2col (output positions pos = oh*OW + ow) into tile (C*KH*KW, nt) with
// leading dimension ldt (default nt), on the calling thread: the conv forward builds and consumes
// one cache-sized tile at a time. pad: the value of the padding (the int8 path's zero point).
// No division per row piece: on the small maps a piece is a few dozen values, and the divisions
// that located it (row -> c, kh, kw; pos -> oh, ow) cost more than copying it.
template <class T>
void im2col_tile(const T* im, int64_t C, int64_t H, int64_t W, int64_t KH, int64_t KW, const Conv2dParams& p,
                 int64_t OH, int64_t OW, int64_t n0, int64_t nt, T* tile, int64_t ldt = -1, T pad = T(0)) {
  const int64_t st = p.stride[1];
  if (ldt < 0) ldt = nt;
  if (C * KH * KW == 0 || nt <= 0) return;
  const int64_t oh_first = n0 / OW, ow_first = n0 - oh_first * OW;
  int64_t c = 0, kh = 0, kw = 0;  // of row r = (c*KH + kh)*KW + kw
  for (T* out = tile; c < C; out += ldt) {
    const T* plane = im + c * H * W;
    // the input column offset of kw and the run [lo, hi) of ow with 0 <= ow*st + off < W
    const int64_t off = kw * p.dilation[1] - p.padding[1];
    const int64_t lo = std::min<int64_t>(OW, off >= 0 ? 0 : (-off + st - 1) / st);
    const int64_t hi = std::max<int64_t>(lo, W - 1 - off < 0 ? 0 : std::min<int64_t>(OW, (W - 1 - off) / st + 1));
    int64_t oh = oh_first, ow0 = ow_first;
    for (int64_t done = 0; done < nt; ++oh, ow0 = 0) {  // the tile's pieces of output rows
      const int64_t ow1 = std::min(OW, ow0 + (nt - done));
      T* orow = out + done;  // orow[ow - ow0] for ow in [ow0, ow1)
      const int64_t ih = oh * p.stride[0] - p.padding[0] + kh * p.dilation[0];
      if (ih < 0 || ih >= H) {
        for (int64_t ow = ow0; ow < ow1; ++ow) orow[ow - ow0] = pad;
      } else {
        const T* irow = plane + ih * W;
        const int64_t a = std::max(ow0, lo), b = std::min(ow1, hi);
        for (int64_t ow = ow0; ow < std::min(ow1, a); ++ow) orow[ow - ow0] = pad;
        if (st == 1) {
          if (a < b) std::copy(irow + a + off, irow + b + off, orow + (a - ow0));
        } else {
          if (a < b) strided_copy(irow + a * st + off, st, b - a, orow + (a - ow0));
        }
        for (int64_t ow = std::max(ow0, std::max(a, b)); ow < ow1; ++ow) orow[ow - ow0] = pad;
      }
      done += ow1 - ow0;
    }
    if (++kw == KW) {
      kw = 0;
      if (++kh == KH) kh = 0, ++c;
    }
  }
}

// im (C,H,W) += col2im(col), col with leading dimension ld (default OH*OW). Parallel over
// channels: each channel's plane is written by one thread.
template <class T>
void col2im_add(Context& ctx, const T* col, int64_t C, int64_t H, int64_t W, int64_t KH, int64_t KW,
                const Conv2dParams& p, int64_t OH, int64_t OW, T* im, int64_t ld = -1) {
  if (ld < 0) ld = OH * OW;
#pragma omp parallel for num_threads(ctx.threads()) schedule(static) if (C * KH * KW * OH * OW > tiling::kCopyParallelMin)
  for (int64_t c = 0; c < C; ++c) {
    T* plane = im + c * H * W;
    for (int64_t kh = 0; kh < KH; ++kh)
      for (int64_t kw = 0; kw < KW; ++kw) {
        const T* in = col + ((c * KH + kh) * KW + kw) * ld;
        for (int64_t oh = 0; oh < OH; ++oh) {
          const int64_t ih = oh * p.stride[0] - p.padding[0] + kh * p.dilation[0];
          if (ih < 0 || ih >= H) continue;
          T* irow = plane + ih * W;
          const T* crow = in + oh * OW;
          for (int64_t ow = 0; ow < OW; ++ow) {
            const int64_t iw = ow * p.stride[1] - p.padding[1] + kw * p.dilation[1];
            if (iw >= 0 && iw < W) irow[iw] += crow[ow];
          }
        }
      }
  }
}

inline int64_t conv_out_size(int64_t in, int64_t k, int64_t s, int64_t pad, int64_t dil) {
  return (in + 2 * pad - dil * (k - 1) - 1) / s + 1;
}

}  // namespace nn::kernels
