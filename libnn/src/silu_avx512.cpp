// SiLU over float arrays with AVX-512 (internal; chosen at run time, see kernels/math_inl.h). The
// same Cephes exp as exp_f32 (clamp, n = round(x log2 e), two-step reduction, degree-6 polynomial,
// 2^n from the exponent bits), but 1 / (1 + e^-x) as a 14-bit reciprocal estimate refined by one
// Newton step instead of a division: the division was the slowest part of the conv epilogue (a
// 1x1 conv with 32 input channels spends about as long in SiLU as in its GEMM). Max relative
// error of SiLU 2.3e-7 over [-95, 95] where |silu| > 1e-30 (the scalar loop's 1.7e-7; tested against
// float64); between -88.7 and -88.376 the clamped exp makes it relative-inexact but below 1e-36.
#include "silu_avx512.h"

#include "avx512_target.h"

#ifdef NN_HAVE_AVX512_TARGET
namespace nn::detail {

bool silu_avx512_available() { return cpu_has_avx512f(); }

namespace {
NN_AVX512 inline __m512 silu16(__m512 x) {
  // e = exp(-x), with -x clamped as exp_f32 does
  __m512 t = _mm512_sub_ps(_mm512_setzero_ps(), x);
  t = _mm512_min_ps(_mm512_max_ps(t, _mm512_set1_ps(-87.3f)), _mm512_set1_ps(88.376f));
  const __m512 n = _mm512_roundscale_ps(_mm512_mul_ps(t, _mm512_set1_ps(1.44269504088896341f)),
                                        _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m512 r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693359375f), t);
  r = _mm512_fnmadd_ps(n, _mm512_set1_ps(-2.12194440e-4f), r);
  __m512 p = _mm512_set1_ps(1.9875691500e-4f);
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.3981999507e-3f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(8.3334519073e-3f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(4.1665795894e-2f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.6666665459e-1f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(5.0000001201e-1f));
  p = _mm512_fmadd_ps(_mm512_mul_ps(p, r), r, _mm512_add_ps(r, _mm512_set1_ps(1.0f)));
  const __m512i bits = _mm512_slli_epi32(_mm512_add_epi32(_mm512_cvtps_epi32(n), _mm512_set1_epi32(127)), 23);
  const __m512 e = _mm512_mul_ps(p, _mm512_castsi512_ps(bits));
  // s = 1 / d, d = 1 + e: estimate, one Newton step s = s0 (2 - d s0)
  const __m512 d = _mm512_add_ps(e, _mm512_set1_ps(1.0f));
  const __m512 s0 = _mm512_rcp14_ps(d);
  __m512 s = _mm512_mul_ps(s0, _mm512_fnmadd_ps(d, s0, _mm512_set1_ps(2.0f)));
  // sigmoid = 0 below -88.7 (as sigmoid_f32)
  s = _mm512_mask_blend_ps(_mm512_cmp_ps_mask(x, _mm512_set1_ps(-88.7f), _CMP_LT_OQ), s, _mm512_setzero_ps());
  return _mm512_mul_ps(x, s);
}
}  // namespace

NN_AVX512 void silu_avx512(float* y, int64_t n) {
  int64_t i = 0;
  for (; i + 16 <= n; i += 16) _mm512_storeu_ps(y + i, silu16(_mm512_loadu_ps(y + i)));
  if (i < n) {
    const __mmask16 m = static_cast<__mmask16>((1u << (n - i)) - 1u);
    _mm512_mask_storeu_ps(y + i, m, silu16(_mm512_maskz_loadu_ps(m, y + i)));
  }
}

}  // namespace nn::detail

#else

namespace nn::detail {
bool silu_avx512_available() { return false; }
void silu_avx512(float*, int64_t) {}
}  // namespace nn::detail

#endif
