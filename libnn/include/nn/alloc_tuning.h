// Process-wide allocator setting for the command-line tools (not used by the library itself).
#pragma once

#ifdef __GLIBC__
#include <malloc.h>
#endif

namespace nn {

// Process-wide: back buffers of 4 MiB and more with transparent huge pages (madvise; nothing
// happens where THP is "never"). A 320-px training step (1.4 GB of activations, gradients and
// im2col columns per step) spent most of its time in page faults and TLB misses with 4 KiB pages
// on this VM: steady state 5.0 -> 2.3 s per step of batch 8 on one thread, the first step
// 18.7 -> 4.7 s. Inference at 640 gained nothing measurable and its peak RSS doubled (193 -> 421
// MB), so the training tools turn it on and the inference tools do not. Defined in tensor.cpp.
void use_huge_pages_for_big_buffers(bool on);

// Activations of hundreds of MB are allocated and freed for every frame / step. By default glibc
// serves each with mmap and unmaps it on free, so every pass pays a page fault per 4 KiB again
// (slow on VMs). Keeping freed memory in the process for reuse measured: inference at 640
// 532 -> 405 ms per frame, a 320-px training step 1.3 -> 1.7 img/s (portable build).
inline void keep_freed_memory_for_reuse() {
#ifdef __GLIBC__
  mallopt(M_MMAP_MAX, 0);
  // Never give the heap top back (-1 disables trimming): a 1 GiB threshold was below the peak of
  // a training step (1.4 GB at 320 px, batch 8), so every step freed > 1 GiB at the top, glibc
  // returned it and the next step page-faulted it in again (21% of a step in the kernel).
  mallopt(M_TRIM_THRESHOLD, -1);
#endif
}

}  // namespace nn
