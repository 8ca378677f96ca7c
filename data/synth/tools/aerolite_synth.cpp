// aerolite-synth: see `aerolite-synth --help` and docs/SYNTH.md.
#include "aerolite/synth/cli.h"

int main(int argc, char** argv) { return aerolite::synth::cli_main(std::vector<std::string>(argv, argv + argc)); }
