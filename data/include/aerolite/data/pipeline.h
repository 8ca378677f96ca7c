// Input pipeline: the paper's center crop (letterbox with 114 for smaller images; optionally a
// larger crop resized to the model size, PipelineConfig::crop) and YOLOv5-style
// augmentations that move boxes and masks with the pixels: mosaic, random scale/translate/rotate
// (affine), image blending (mixup), HSV jitter, vertical and horizontal flips.
//
// Every sample is a pure function of (seed, epoch, index): its random numbers come from a generator
// seeded by those three values only, so samples do not depend on thread scheduling or worker count.
//
// Instance masks travel through the transforms as RegionMasks warped with the same matrix and the
// same (bilinear) interpolation as the image; boxes are then the tight bounds of the moved masks
// (box-only instances move their corners), so boxes, masks and pixels stay consistent.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "aerolite/data/coco.h"

namespace aerolite::data {

// YOLOv5 hyp.scratch-low names and defaults (flipud 0 as YOLOv5; turn it on for top-down UAV views).
struct PipelineConfig {
  int imgsz = 640;
  // 0: center crop to imgsz (the paper's crop at the model size). > 0: center crop to `crop` (padded
  // with pad_value where smaller), then area-resize to imgsz: what the warning system feeds the
  // model (aerolite-infer --crop 640 --imgsz 256), labels and masks moved exactly with the pixels.
  int crop = 0;
  double hsv_h = 0.015, hsv_s = 0.7, hsv_v = 0.4;
  double degrees = 0, translate = 0.1, scale = 0.5, shear = 0;
  double flipud = 0.0, fliplr = 0.5;
  double mosaic = 1.0, mixup = 0.0;
  // Random convolution (RandConv, Xu et al. 2021; not in YOLOv5): the share of training samples whose
  // pixels pass through a random k x k colour filter, blended with the original. It scrambles local
  // texture and colour while keeping every shape, so a model cannot key on one renderer's texture
  // (issue 17: the shipped model learned "grainy = ground"). 0 = off (the rest of a sample unchanged).
  double randconv = 0.0;
  bool augment = true;
  // YOLOv5 box_candidates after the affine step: a box is kept as a detection target when it is
  // wider and taller than wh_thr pixels, keeps more than area_thr of its (scaled) area and has an
  // aspect ratio below ar_thr. Its mask pixels stay in the class masks either way.
  double wh_thr = 2, ar_thr = 100, area_thr = 0.01;
  int pad_value = 114;
};

struct Box {
  int class_id;
  float x1, y1, x2, y2;  // sample pixels
};

// One instance after the transforms.
struct SampleInstance {
  int64_t ann_id = 0;
  int class_id = -1;
  bool iscrowd = false;
  bool has_mask = false;
  RegionMask mask;          // in sample pixels (0/1)
  float box[4] = {0, 0, 0, 0};  // x1,y1,x2,y2: tight bounds of the mask, or the moved box
  bool is_target = true;    // false: crowd, or dropped by the box candidate rule (mask pixels kept)
};

struct Sample {
  cv::Mat image;                     // imgsz x imgsz, 8UC3 RGB
  std::vector<Box> boxes;            // detection targets: instances with is_target
  std::vector<cv::Mat> class_masks;  // one 8UC1 imgsz x imgsz 0/1 mask per class
  int64_t image_id = 0;
  std::string path;
  std::vector<SampleInstance> instances;  // every instance with pixels in the sample
};

class Rng;

// --- Transforms (the building blocks; exposed for tests and tools) ---------------------------------
// The image being transformed with its instances, in the current canvas' pixels.
struct Work {
  cv::Mat image;  // 8UC3 RGB
  std::vector<SampleInstance> instances;
  int64_t image_id = 0;
  std::string path;
};

// Decodes the image and rasterises its instances at native resolution.
Work load_work(const ImageRecord& rec);
// Builds a Work from an image already in memory (rec gives the instances; its size must match).
Work make_work(const ImageRecord& rec, const cv::Mat& rgb);
// Moves the canvas by an integer offset: output pixel (x, y) = input pixel (x - dx, y - dy), output
// size `size`, uncovered pixels `pad`. Instances are clipped to `keep` (output pixels; default all).
Work translate_crop(const Work& w, int dx, int dy, cv::Size size, int pad, cv::Rect keep = cv::Rect());
// The paper's center crop: each side longer than imgsz is center-cropped to imgsz; with letterbox,
// each shorter side is then padded (centered) to imgsz with `pad`, giving imgsz x imgsz.
Work center_crop(const Work& w, int imgsz, bool letterbox, int pad = 114);
// Area resize to `size` (cv::INTER_AREA, as the warning system resizes its crop). Instances follow
// the same scale with pixel edges mapped exactly (edge x -> x * size / old size): masks warped,
// boxes from the masks, box-only instances scaled.
Work resize_area(const Work& w, cv::Size size);
// center_crop to `crop` (0: imgsz), then resize_area by imgsz / crop (the whole canvas: with
// letterbox that is imgsz x imgsz; without, a side shorter than the crop is scaled by the same factor).
Work crop_resize(const Work& w, int crop, int imgsz, bool letterbox, int pad = 114);
Work flip_lr(const Work& w);
Work flip_ud(const Work& w);
// Image only: YOLOv5 augment_hsv with gains (1 + r * g) already drawn (gains near 1).
void hsv_apply(cv::Mat& rgb, double gain_h, double gain_s, double gain_v);
// Image only: out_c = sum_i K[c][i] * in_i (k x k correlation, reflected border), each output channel
// then scaled to the input channel's mean and standard deviation, and the result blended as
// alpha * in + (1 - alpha) * out. kernel: 3 * 3 * k * k weights [c][i][y][x], k odd.
void randconv_apply(cv::Mat& rgb, int k, const std::vector<float>& kernel, double alpha);
// Draws one random convolution (k in {1, 3, 5, 7}, weights N(0, 1 / (3 k^2)), alpha in [0, 1)) and
// applies it.
void randconv_random(cv::Mat& rgb, Rng& rng);
// Warps with a 2x3 matrix to `size` (bilinear, border `pad`). With `filter`, box candidates are
// checked against the warped boxes before (scaled by `scale`) using the config's thresholds.
Work warp_affine(const Work& w, const cv::Matx23d& m, cv::Size size, int pad, bool filter = false,
                 double scale = 1.0, const PipelineConfig& cfg = {});
// YOLOv5 load_mosaic placement of 4 tiles around (xc, yc) on a 2s x 2s canvas filled with `pad`.
Work mosaic4(const std::array<Work, 4>& tiles, int s, int xc, int yc, int pad = 114);
// Blends r * a + (1 - r) * b (same size); instances of both.
Work mixup(const Work& a, const Work& b, double r);
// Class masks and targets for a finished canvas.
Sample finish(Work w, int num_classes);

// Deterministic random numbers (mt19937_64 and our own distributions: identical on every platform).
class Rng {
 public:
  explicit Rng(uint64_t seed);
  static uint64_t mix(uint64_t seed, int64_t epoch, uint64_t index);  // seed for one sample
  double uniform();                     // [0, 1)
  double uniform(double a, double b);   // [a, b)
  int64_t randint(int64_t n);           // [0, n)
  double beta(double a, double b);      // integer a, b (sums of exponentials)
  uint64_t next();

 private:
  uint64_t s_[4];
};

// YOLOv5 random_perspective matrix (no perspective term): rotation+scale about the input's center,
// shear, then translation to (0.5 +- translate) of the output size.
cv::Matx23d random_affine(Rng& rng, const PipelineConfig& cfg, cv::Size in, cv::Size out, double* scale_out);

class Pipeline {
 public:
  Pipeline(std::shared_ptr<const CocoDataset> dataset, PipelineConfig cfg);

  size_t size() const { return ds_->images.size(); }
  int num_classes() const { return static_cast<int>(ds_->class_names.size()); }
  const PipelineConfig& config() const { return cfg_; }
  const CocoDataset& dataset() const { return *ds_; }

  // cfg.augment ? train_sample : val_sample.
  Sample sample(uint64_t seed, int64_t epoch, size_t index) const;
  // Augmented sample `index` of `epoch`: a function of (seed, epoch, index) only. Thread-safe.
  Sample train_sample(uint64_t seed, int64_t epoch, size_t index) const;
  // No augmentation: center crop / letterbox only.
  Sample val_sample(size_t index) const;

 private:
  Work load_cropped(size_t index) const;  // center crop without padding (mosaic tiles)
  Work mosaic_work(Rng& rng, size_t index) const;
  Work single_work(Rng& rng, size_t index) const;

  std::shared_ptr<const CocoDataset> ds_;
  PipelineConfig cfg_;
};

// Draws masks (translucent) and boxes with class names onto a copy of the sample image (RGB).
cv::Mat draw_sample(const Sample& s, const std::vector<std::string>& class_names);

}  // namespace aerolite::data
