// Command line of aerolite-synth (kept in the library so the tests can exercise the parser).
#pragma once

#include <string>
#include <vector>

namespace aerolite::synth {

// Runs the CLI; returns the process exit code (0 ok, 1 runtime error, 2 usage error).
int cli_main(const std::vector<std::string>& args);

std::string cli_usage();

}  // namespace aerolite::synth
