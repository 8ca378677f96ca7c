// bench_synth: generation speed of the landing simulator as one JSON line: aerolite-synth bench.
//   bench_synth [--width W --height H | --imgsz S] [--workers N] [--frames N]   (default 640x640, 2, 300)
#include "aerolite/synth/cli.h"

int main(int argc, char** argv) {
  std::vector<std::string> args = {"aerolite-synth", "bench"};
  args.insert(args.end(), argv + 1, argv + argc);
  return aerolite::synth::cli_main(args);
}
