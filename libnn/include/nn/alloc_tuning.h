// Process-wide allocator setting for the command-line tools (not used by the library itself).
#pragma once

#ifdef __GLIBC__
#include <malloc.h>
#endif

namespace nn {

// Process-wide: back buffers of 4 MiB and more with transparent huge pages (madvise; nothing
// happens where THP is "never"). Training steps allocate over a GB of activations, gradients and
// columns per step, and with 4 KiB pages most of a step went to page faults and TLB misses;
// inference gained nothing and its peak RSS doubled. So the training tools turn it on and the
// inference tools do not (the measurements: docs/PERFORMANCE.md, "What made it faster").
// Defined in tensor.cpp.
void use_huge_pages_for_big_buffers(bool on);

// Activations of hundreds of MB are allocated and freed for every frame / step. By default glibc
// serves each with mmap and unmaps it on free, so every pass pays a page fault per 4 KiB again
// (slow on VMs); freed memory is kept in the process for reuse instead (measured in
// docs/PERFORMANCE.md).
inline void keep_freed_memory_for_reuse() {
#ifdef __GLIBC__
  mallopt(M_MMAP_MAX, 0);
  // Never give the heap top back (-1 disables trimming): any fixed threshold below a training
  // step's peak makes every step return the top of the heap and page-fault it in again.
  mallopt(M_TRIM_THRESHOLD, -1);
#endif
}

}  // namespace nn
