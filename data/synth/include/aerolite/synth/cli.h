// Command line of aerolite-synth (kept in the library so the tests can exercise the parser).
#pragma once

#include <string>
#include <vector>

namespace aerolite::synth {

// Runs the CLI (args[0]: the program name); returns the process exit code (0 ok, 1 runtime error,
// 2 usage error). The options: `aerolite-synth --help-all`, docs/SYNTH.md.
int cli_main(const std::vector<std::string>& args);

}  // namespace aerolite::synth
