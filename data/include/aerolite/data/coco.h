// Reader for standard COCO instance annotations (as CVAT, Roboflow, labelme2coco and the Kaggle
// UAVLandData export write them): polygons, RLE (plain and compressed), iscrowd, any category ids,
// category names mapped to the model's classes case-insensitively. See docs/DATA.md.
//
// Error policy: a file that cannot be used (malformed JSON, wrong JSON types, duplicate image or
// category ids) raises DataError naming the file and, where there is one, the annotation or image id.
// Problems a user expects to be skipped (missing image file, unreadable or zero-size image, a polygon
// out of range or degenerate, an unknown category, an annotation of an unknown image) add a warning
// naming the file and the ids, and the item is skipped (or clipped, for polygons slightly outside).
#pragma once

#include <cstdint>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "aerolite/data/mask.h"

namespace aerolite::data {

struct DataError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// The model's classes, in index order (SPEC section 1).
const std::vector<std::string>& default_class_names();  // {"nest", "qrcode", "house"}

struct Instance {
  int64_t ann_id = 0;
  int class_id = -1;         // index into CocoDataset::class_names
  int64_t category_id = 0;   // the file's category id
  float box[4] = {0, 0, 0, 0};  // x1, y1, x2, y2 in native pixels (COCO bbox x, y, x+w, y+h)
  std::vector<std::vector<float>> polygons;  // each x0,y0,x1,y1,... (>= 3 points), native pixels
  std::optional<Rle> rle;                    // when the segmentation is RLE (size == image size)
  bool iscrowd = false;
  float area = 0;  // the file's area, or the mask area when the file has none
  bool has_mask() const { return !polygons.empty() || rle.has_value(); }
};

struct ImageRecord {
  int64_t id = 0;
  std::string file_name;  // as in the file
  std::string path;       // resolved path of the image file
  int width = 0, height = 0;
  std::vector<Instance> instances;
};

struct CocoDataset {
  std::vector<std::string> class_names;
  std::vector<ImageRecord> images;
  std::vector<std::string> warnings;
  std::string source;  // the annotation file
  size_t num_instances() const;
};

struct CocoOptions {
  // The model's classes in index order. An entry may list aliases separated by '|'
  // ("qrcode|qr"); the first is the class's name. Matching ignores case and every character that is
  // not a letter or digit, so "QRcode", "QR code", "qr_code" and "QR-Code" all match "qrcode".
  std::vector<std::string> class_names = default_class_names();
  bool missing_images_fatal = false;     // else: warning, image skipped
  bool check_images = true;              // stat each image file and read its header size
  bool unknown_categories_fatal = false;  // else: warning, annotations of the category skipped
  // A polygon point more than this many pixels outside the image gives a warning (the polygon is
  // clipped to the image by rasterisation in any case; one entirely outside is dropped).
  float out_of_range_tolerance = 1.0f;
  bool keep_images_without_instances = true;  // background images
};

// Reads `annotations_json`; image paths resolve against `image_dir` (file_name as written, then its
// last path component; an absolute file_name is used as is).
CocoDataset load_coco(const std::string& annotations_json, const std::string& image_dir,
                      const CocoOptions& opt = {});
// Same from JSON text; `source` names the text in messages.
CocoDataset parse_coco(const std::string& json_text, const std::string& source, const std::string& image_dir,
                       const CocoOptions& opt = {});

// Index of `name` in `class_names` by the matching rule above, or -1.
int match_class(const std::vector<std::string>& class_names, const std::string& name);
std::string class_display_name(const std::string& class_entry);  // the part before the first '|'

// --- Rasterisation -------------------------------------------------------------------------------
// The instance's mask (union of its polygons, or its RLE) at native resolution `width` x `height`
// (the image's size): 8UC1 with 0/1.
cv::Mat rasterize_instance(const Instance& inst, int width, int height);
// The same at another resolution: polygons are scaled by out/native (and rasterised by the COCO rule
// at the output size), RLE masks are resampled (nearest).
cv::Mat rasterize_instance(const Instance& inst, int native_width, int native_height, int out_width,
                           int out_height);
// Only inside the mask's bounding rectangle (native resolution); what the input pipeline uses.
RegionMask rasterize_instance_region(const Instance& inst, int width, int height);
// One 8UC1 0/1 mask per class: the union of the class's instance masks (crowd regions included).
std::vector<cv::Mat> rasterize_class_masks(const ImageRecord& img, int num_classes, int out_width = 0,
                                           int out_height = 0);  // 0: native size
// Boxes scaled to out_width x out_height (0: native); crowd instances left out unless asked.
struct ClassBox {
  int class_id;
  float x1, y1, x2, y2;
};
std::vector<ClassBox> instance_boxes(const ImageRecord& img, int out_width = 0, int out_height = 0,
                                     bool include_crowd = false);

// --- Images ----------------------------------------------------------------------------------------
// Width and height from a PNG, JPEG, BMP, GIF or WebP header without decoding; nullopt when the file
// is empty, unreadable or not one of those formats. (JPEG: the stored size, before EXIF rotation.)
std::optional<cv::Size> read_image_size(const std::string& path);
// Decodes to 8UC3 RGB. When the decoded size differs from expected (if given) only by an EXIF
// rotation, decodes again without applying the orientation. Throws DataError naming the path.
cv::Mat decode_image_rgb(const std::string& path, int expected_width = 0, int expected_height = 0);

}  // namespace aerolite::data
