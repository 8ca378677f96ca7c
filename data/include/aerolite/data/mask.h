// COCO mask encodings: run-length (RLE, plain and compressed-string) and polygons.
//
// Semantics follow the COCO API (pycocotools' maskApi.c) exactly, so that areas and pixel sets equal
// what pycocotools computes for the same annotation:
//   - an RLE lists alternating run lengths of 0s and 1s (starting with 0s) over the pixels in
//     column-major order (index = x * height + y);
//   - a polygon is rasterised by the COCO rule (boundary upsampled 5x, pixel (x, y) is inside when the
//     column x's crossing points enclose row y), which is what `annToMask` returns;
//   - the compressed string form is COCO's LEB128-like code: 5 bits a character in ASCII 48..111, each
//     count after the second stored as a difference to the count two before it.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

namespace aerolite::data {

struct Rle {
  int height = 0, width = 0;
  std::vector<uint32_t> counts;  // alternating 0-runs and 1-runs, column-major; sum == height * width
};

// A binary mask stored only inside its bounding rectangle: `mask` is 8UC1 with values 0/1 and size
// roi.size(); pixels outside `roi` are 0. An empty roi means an empty mask.
struct RegionMask {
  cv::Rect roi;
  cv::Mat mask;
  bool empty() const { return roi.area() == 0; }
  int64_t area() const;  // number of 1-pixels
};

// Encode / decode.
Rle rle_from_polygon(const std::vector<float>& xy, int height, int width);  // xy: x0,y0,x1,y1,...
Rle rle_from_mask(const cv::Mat& mask);                                     // 8UC1, nonzero = 1
cv::Mat rle_to_mask(const Rle& rle);                                        // 8UC1 0/1, height x width
RegionMask rle_to_region(const Rle& rle);                                   // tight bounding rect
std::string rle_to_string(const Rle& rle);                                  // COCO compressed counts
// Throws std::invalid_argument on characters outside the code or counts that do not fit.
Rle rle_from_string(const std::string& counts, int height, int width);
uint64_t rle_area(const Rle& rle);
uint64_t rle_total(const Rle& rle);                       // sum of counts (== height*width when valid)
cv::Rect rle_bbox(const Rle& rle);                         // empty rect for an empty mask
// OR `rle` into `region_or_mask`, which covers `roi` of the full image (values set to 1).
void rle_paint(const Rle& rle, cv::Mat& dst, cv::Rect dst_roi);

// Up-right bounding rectangle of the nonzero pixels of an 8UC1 mask (empty when none).
cv::Rect mask_bbox(const cv::Mat& mask);

}  // namespace aerolite::data
