// make_toy_dataset DIR [N] [SIZE] [SEED]: writes the toy COCO dataset of toy_dataset.h (for shell tests).
#include "aerolite/cli.h"
#include "toy_dataset.h"

int main(int argc, char** argv) {
  std::string dir;
  int n = 8, size = 128;
  uint64_t seed = 7;
  CLI::App app{"Writes the toy COCO dataset of tests/toy_dataset.h (for the shell tests).", "make_toy_dataset"};
  aerolite::cli::setup(app);
  app.add_option("DIR", dir, "Output folder")->required();
  app.add_option("N", n, "Images")->check(CLI::PositiveNumber);
  app.add_option("SIZE", size, "Image side in pixels")->check(CLI::PositiveNumber);
  app.add_option("SEED", seed, "Seed")->check(CLI::NonNegativeNumber);
  if (auto rc = aerolite::cli::parse(app, argc, argv)) return *rc;
  make_toy_dataset(dir, n, size, seed);
  return 0;
}
