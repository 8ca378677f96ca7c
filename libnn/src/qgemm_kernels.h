// Micro-kernels of the int8 GEMM (internal header of gemm_int8.cpp and qgemm_x86.cpp).
//   C tile (8, 48) = (store) or += (add) Ap x Bp over gc groups of 4 k values:
//   Ap: gc x 8 rows x 4 s8 (a packed A panel from group g0 on), Bp: gc x 48 columns x 4 u8.
#pragma once

#include <cstdint>

namespace nn::detail {

constexpr int64_t kQgemmMR = 8, kQgemmNR = 48, kQgemmKG = 4;

using QgemmTile = void (*)(int64_t gc, const int8_t* Ap, const uint8_t* Bp, int32_t* C, int64_t ldc, bool store);

void qgemm_tile_portable(int64_t gc, const int8_t* Ap, const uint8_t* Bp, int32_t* C, int64_t ldc, bool store);
// x86-64 only (elsewhere: not available, never called)
bool qgemm_vnni_available();
void qgemm_tile_vnni(int64_t gc, const int8_t* Ap, const uint8_t* Bp, int32_t* C, int64_t ldc, bool store);
bool qgemm_avx2_available();
void qgemm_tile_avx2(int64_t gc, const int8_t* Ap, const uint8_t* Bp, int32_t* C, int64_t ldc, bool store);

}  // namespace nn::detail
