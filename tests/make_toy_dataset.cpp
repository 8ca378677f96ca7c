// make_toy_dataset DIR [N] [SIZE] [SEED]: writes the toy COCO dataset of toy_dataset.h (for shell tests).
#include <cstdlib>

#include "toy_dataset.h"

int main(int argc, char** argv) {
  if (argc < 2) return 2;
  make_toy_dataset(argv[1], argc > 2 ? std::atoi(argv[2]) : 8, argc > 3 ? std::atoi(argv[3]) : 128,
                   argc > 4 ? std::strtoull(argv[4], nullptr, 10) : 7);
  return 0;
}
