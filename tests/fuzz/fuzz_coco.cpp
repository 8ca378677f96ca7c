// libFuzzer harness: aerolite::data::parse_coco (polygons, plain and compressed RLE, iscrowd, categories), then the
// rasterisers the input pipeline runs on what it returned (native region, one output size, class masks, boxes).
// Contract: DataError or a dataset (with warnings); no image file is read (check_images off).
#include <cstddef>
#include <cstdint>
#include <string>

#include "aerolite/data/coco.h"

using namespace aerolite::data;

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  CocoOptions opt;
  opt.check_images = false;
  try {
    const CocoDataset ds = parse_coco(text, "fuzz.json", "/nonexistent-fuzz-images", opt);
    for (const ImageRecord& img : ds.images) {
      // Rasterise only what a real image could be (the image's own size bounds the work: 4 Mpixel here).
      if (static_cast<int64_t>(img.width) * img.height > (int64_t(1) << 22)) continue;
      for (const Instance& inst : img.instances) (void)rasterize_instance_region(inst, img.width, img.height);
      (void)rasterize_class_masks(img, static_cast<int>(ds.class_names.size()), 32, 32);
      (void)instance_boxes(img, 64, 48, true);
    }
  } catch (const DataError&) {
  }
  return 0;
}
