// Process-wide OpenMP wait policy for the command-line tools (not used by the library itself).
#pragma once

#include <cstdlib>
#if defined(__linux__)
#include <unistd.h>
#endif

namespace nn {

// libgomp's default policy keeps idle worker threads spinning between parallel regions. When
// anything else needs the cores (a camera capture thread, alert senders, the training data
// loader, another process), the spinning threads take time from the working ones and every
// barrier waits for a descheduled thread: with one of the two cores busy, a 2-thread pass took
// about twice as long as with OMP_WAIT_POLICY=passive, and even on idle cores spinning was not
// faster (docs/PERFORMANCE.md has the figures). libgomp reads the variable only when the program
// starts, so when neither OMP_WAIT_POLICY nor GOMP_SPINCOUNT is set this sets the passive policy
// and re-executes the program once (same pid, arguments and environment otherwise). Call it
// first in main; a user's own setting is left alone (OMP_WAIT_POLICY=active restores spinning).
inline void use_passive_openmp_wait(char** argv) {
#if defined(__linux__) && defined(_OPENMP)
  if (std::getenv("OMP_WAIT_POLICY") || std::getenv("GOMP_SPINCOUNT")) return;
  if (setenv("OMP_WAIT_POLICY", "passive", 1) != 0) return;
  execv("/proc/self/exe", argv);  // returns only on failure: then run on with the default policy
#else
  (void)argv;
#endif
}

}  // namespace nn
