// The version of this build: the project version and the commit it was built from (cli/version.cmake).
#pragma once

namespace aerolite {
const char* version();  // "0.1.0" (CMakeLists.txt project VERSION)
const char* commit();   // git describe of the source tree at build time, e.g. "99455b7c1a2f-dirty"; "unknown" without git
}  // namespace aerolite
