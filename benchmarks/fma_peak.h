// Measured FP32 FMA peak of this machine: the ceiling the benchmarks quote percentages of.
#pragma once

namespace aerolite::bench {

struct FmaPeak {
  double gflops = 0;       // multiply and add counted separately (2 per FMA lane)
  int lanes = 0;           // float lanes of the vector unit used (16 AVX-512, 8 AVX2, 1 scalar)
  const char* isa = "";    // "avx512f", "avx2+fma" or "scalar"
};

// Runs independent FMA chains (enough accumulators to hide the FMA latency) on `threads`
// OpenMP threads for about `seconds`, best of three rounds.
FmaPeak measure_fma_peak(int threads, double seconds = 0.3);

}  // namespace aerolite::bench
