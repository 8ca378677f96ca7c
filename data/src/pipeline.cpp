// Input pipeline: center crop / letterbox and YOLOv5-style augmentations (see pipeline.h).
#include "aerolite/data/pipeline.h"

#include <algorithm>
#include <cmath>

#include <opencv2/imgproc.hpp>

namespace aerolite::data {

// --- Rng -----------------------------------------------------------------------------------------

namespace {
uint64_t splitmix64(uint64_t& x) {
  uint64_t z = (x += 0x9E3779B97F4A7C15ull);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}
uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
}  // namespace

Rng::Rng(uint64_t seed) {
  uint64_t x = seed;
  for (auto& s : s_) s = splitmix64(x);
}

uint64_t Rng::mix(uint64_t seed, int64_t epoch, uint64_t index) {
  uint64_t x = seed ^ 0x6A09E667F3BCC908ull;
  uint64_t h = splitmix64(x);
  x = h ^ static_cast<uint64_t>(epoch);
  h = splitmix64(x);
  x = h ^ (index * 0xD1B54A32D192ED03ull);
  return splitmix64(x);
}

uint64_t Rng::next() {  // xoshiro256**
  const uint64_t result = rotl(s_[1] * 5, 7) * 9;
  const uint64_t t = s_[1] << 17;
  s_[2] ^= s_[0];
  s_[3] ^= s_[1];
  s_[1] ^= s_[2];
  s_[0] ^= s_[3];
  s_[2] ^= t;
  s_[3] = rotl(s_[3], 45);
  return result;
}

double Rng::uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }
double Rng::uniform(double a, double b) { return a + (b - a) * uniform(); }
int64_t Rng::randint(int64_t n) { return n <= 1 ? 0 : static_cast<int64_t>(uniform() * static_cast<double>(n)) % n; }
double Rng::beta(double a, double b) {
  auto gamma_int = [&](int k) {
    double g = 0;
    for (int i = 0; i < k; ++i) g -= std::log(1.0 - uniform());
    return g;
  };
  const double x = gamma_int(std::max(1, static_cast<int>(std::lround(a))));
  const double y = gamma_int(std::max(1, static_cast<int>(std::lround(b))));
  return x / (x + y);
}

// --- transforms ------------------------------------------------------------------------------------

namespace {

cv::Rect tight_roi(const SampleInstance& si) {
  if (si.mask.empty()) return {};
  const cv::Rect b = mask_bbox(si.mask.mask);
  return b.area() ? b + si.mask.roi.tl() : cv::Rect();
}

void set_box_from_mask(SampleInstance& si) {
  const cv::Rect t = tight_roi(si);
  if (t.area() && t != si.mask.roi) {
    si.mask.mask = si.mask.mask(t - si.mask.roi.tl());
    si.mask.roi = t;
  }
  if (!t.area()) si.mask = RegionMask{};
  si.box[0] = float(t.x), si.box[1] = float(t.y), si.box[2] = float(t.x + t.width), si.box[3] = float(t.y + t.height);
}

// Shifts instances by (dx, dy) and clips them to `keep`; drops those left without pixels.
std::vector<SampleInstance> shift_instances(const std::vector<SampleInstance>& in, int dx, int dy, cv::Rect keep) {
  std::vector<SampleInstance> out;
  out.reserve(in.size());
  for (const auto& si : in) {
    SampleInstance o = si;
    if (si.has_mask) {
      const cv::Rect moved = si.mask.roi + cv::Point(dx, dy);
      const cv::Rect clip = moved & keep;
      if (clip.area() == 0) continue;
      o.mask.roi = clip;
      o.mask.mask = si.mask.mask(clip - moved.tl());
      set_box_from_mask(o);  // tight again after clipping
      if (o.mask.empty()) continue;
    } else {
      const float x1 = std::max(si.box[0] + dx, float(keep.x)), y1 = std::max(si.box[1] + dy, float(keep.y));
      const float x2 = std::min(si.box[2] + dx, float(keep.x + keep.width)), y2 = std::min(si.box[3] + dy, float(keep.y + keep.height));
      if (x2 <= x1 || y2 <= y1) continue;
      o.box[0] = x1, o.box[1] = y1, o.box[2] = x2, o.box[3] = y2;
    }
    out.push_back(std::move(o));
  }
  return out;
}

}  // namespace

Work make_work(const ImageRecord& rec, const cv::Mat& rgb) {
  if (rgb.type() != CV_8UC3 || rgb.cols != rec.width || rgb.rows != rec.height)
    throw DataError("image '" + rec.path + "' (id " + std::to_string(rec.id) + "): pixels are " + std::to_string(rgb.cols) +
                    "x" + std::to_string(rgb.rows) + " but the record says " + std::to_string(rec.width) + "x" +
                    std::to_string(rec.height));
  Work w;
  w.image = rgb;
  w.image_id = rec.id;
  w.path = rec.path;
  w.instances.reserve(rec.instances.size());
  for (const auto& inst : rec.instances) {
    SampleInstance si;
    si.ann_id = inst.ann_id;
    si.class_id = inst.class_id;
    si.iscrowd = inst.iscrowd;
    si.is_target = !inst.iscrowd;
    si.has_mask = inst.has_mask();
    if (si.has_mask) {
      si.mask = rasterize_instance_region(inst, rec.width, rec.height);
      if (si.mask.empty()) continue;
      const cv::Rect r = si.mask.roi;
      si.box[0] = float(r.x), si.box[1] = float(r.y), si.box[2] = float(r.x + r.width), si.box[3] = float(r.y + r.height);
    } else {
      std::copy(inst.box, inst.box + 4, si.box);
    }
    w.instances.push_back(std::move(si));
  }
  return w;
}

Work load_work(const ImageRecord& rec) {
  cv::Mat rgb;
  try {
    rgb = decode_image_rgb(rec.path, rec.width, rec.height);
  } catch (const DataError& e) {
    throw DataError(std::string(e.what()) + " (image id " + std::to_string(rec.id) + ")");
  }
  return make_work(rec, rgb);
}

Work translate_crop(const Work& w, int dx, int dy, cv::Size size, int pad, cv::Rect keep) {
  Work out;
  out.image_id = w.image_id;
  out.path = w.path;
  out.image = cv::Mat(size, CV_8UC3, cv::Scalar::all(pad));
  const cv::Rect canvas(0, 0, size.width, size.height);
  const cv::Rect placed = cv::Rect(dx, dy, w.image.cols, w.image.rows) & canvas;
  if (placed.area()) w.image(placed - cv::Point(dx, dy)).copyTo(out.image(placed));
  if (keep.area() == 0) keep = canvas;
  keep &= placed;
  out.instances = shift_instances(w.instances, dx, dy, keep);
  return out;
}

Work center_crop(const Work& w, int imgsz, bool letterbox, int pad) {
  const int W = w.image.cols, H = w.image.rows;
  int dx = 0, dy = 0, ow = W, oh = H;
  if (W > imgsz) dx = -((W - imgsz) / 2), ow = imgsz;
  else if (letterbox) dx = (imgsz - W) / 2, ow = imgsz;
  if (H > imgsz) dy = -((H - imgsz) / 2), oh = imgsz;
  else if (letterbox) dy = (imgsz - H) / 2, oh = imgsz;
  if (dx == 0 && dy == 0 && ow == W && oh == H) return w;
  return translate_crop(w, dx, dy, cv::Size(ow, oh), pad);
}

Work flip_lr(const Work& w) {
  Work out;
  out.image_id = w.image_id;
  out.path = w.path;
  cv::flip(w.image, out.image, 1);
  const int W = w.image.cols;
  out.instances = w.instances;
  for (auto& si : out.instances) {
    if (si.has_mask) {
      si.mask.roi.x = W - si.mask.roi.x - si.mask.roi.width;
      cv::Mat f;
      cv::flip(si.mask.mask, f, 1);
      si.mask.mask = f;
    }
    const float x1 = W - si.box[2], x2 = W - si.box[0];
    si.box[0] = x1, si.box[2] = x2;
  }
  return out;
}

Work flip_ud(const Work& w) {
  Work out;
  out.image_id = w.image_id;
  out.path = w.path;
  cv::flip(w.image, out.image, 0);
  const int H = w.image.rows;
  out.instances = w.instances;
  for (auto& si : out.instances) {
    if (si.has_mask) {
      si.mask.roi.y = H - si.mask.roi.y - si.mask.roi.height;
      cv::Mat f;
      cv::flip(si.mask.mask, f, 0);
      si.mask.mask = f;
    }
    const float y1 = H - si.box[3], y2 = H - si.box[1];
    si.box[1] = y1, si.box[3] = y2;
  }
  return out;
}

void hsv_apply(cv::Mat& rgb, double gain_h, double gain_s, double gain_v) {
  CV_Assert(rgb.type() == CV_8UC3);
  cv::Mat hsv;
  cv::cvtColor(rgb, hsv, cv::COLOR_RGB2HSV);
  uint8_t lut[3][256];
  for (int x = 0; x < 256; ++x) {
    lut[0][x] = static_cast<uint8_t>(static_cast<int>(x * gain_h) % 180);  // YOLOv5: (x * r) % 180, truncated
    lut[1][x] = static_cast<uint8_t>(std::clamp(x * gain_s, 0.0, 255.0));
    lut[2][x] = static_cast<uint8_t>(std::clamp(x * gain_v, 0.0, 255.0));
  }
  for (int y = 0; y < hsv.rows; ++y) {
    uint8_t* p = hsv.ptr<uint8_t>(y);
    for (int x = 0; x < hsv.cols; ++x, p += 3) {
      p[0] = lut[0][p[0]];
      p[1] = lut[1][p[1]];
      p[2] = lut[2][p[2]];
    }
  }
  cv::cvtColor(hsv, rgb, cv::COLOR_HSV2RGB);
}

void randconv_apply(cv::Mat& rgb, int k, const std::vector<float>& kernel, double alpha) {
  CV_Assert(rgb.type() == CV_8UC3);
  if (k < 1 || k % 2 == 0 || kernel.size() != static_cast<size_t>(9 * k * k))
    throw DataError("randconv: kernel of " + std::to_string(kernel.size()) + " weights for k = " + std::to_string(k) +
                    " (expected odd k and 3 * 3 * k * k weights)");
  cv::Mat f;
  rgb.convertTo(f, CV_32FC3);
  std::vector<cv::Mat> in(3), out(3);
  cv::split(f, in);
  for (int c = 0; c < 3; ++c) {
    out[c] = cv::Mat::zeros(rgb.size(), CV_32F);
    for (int i = 0; i < 3; ++i) {
      const cv::Mat K(k, k, CV_32F, const_cast<float*>(kernel.data() + (c * 3 + i) * k * k));
      cv::Mat t;
      cv::filter2D(in[i], t, CV_32F, K, cv::Point(-1, -1), 0, cv::BORDER_REFLECT_101);
      out[c] += t;
    }
    // the input channel's mean and contrast: a filter changes texture and colour, not exposure
    cv::Scalar mi, si, mo, so;
    cv::meanStdDev(in[c], mi, si);
    cv::meanStdDev(out[c], mo, so);
    const double g = so[0] > 1e-6 ? si[0] / so[0] : 0.0;
    out[c] = (out[c] - mo[0]) * g + mi[0];
    out[c] = alpha * in[c] + (1 - alpha) * out[c];
  }
  cv::merge(out, f);
  f.convertTo(rgb, CV_8UC3);  // rounds and saturates
}

void randconv_random(cv::Mat& rgb, Rng& rng) {
  static const int kSizes[] = {1, 3, 5, 7};
  const int k = kSizes[rng.randint(4)];
  const double sigma = 1.0 / std::sqrt(3.0 * k * k);
  std::vector<float> kernel(9 * k * k);
  // Box-Muller from our own uniforms (identical on every platform)
  for (size_t j = 0; j < kernel.size(); ++j) {
    const double u1 = 1.0 - rng.uniform(), u2 = rng.uniform();
    kernel[j] = static_cast<float>(sigma * std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2));
  }
  randconv_apply(rgb, k, kernel, rng.uniform());
}

namespace {

// The instances moved by the 2x3 matrix m (pixel centers at integers) onto a canvas of `size`: masks
// warped bilinearly (0/1 in, 0/1 out), boxes from the moved masks; box-only instances move their
// corners. With `filter`, the box candidate rule of warp_affine.
std::vector<SampleInstance> warp_instances(const std::vector<SampleInstance>& in, const cv::Matx23d& m, cv::Size size,
                                           bool filter, double scale, const PipelineConfig& cfg) {
  std::vector<SampleInstance> out;
  const cv::Rect canvas(0, 0, size.width, size.height);
  auto apply = [&](double x, double y) {
    return cv::Point2d(m(0, 0) * x + m(0, 1) * y + m(0, 2), m(1, 0) * x + m(1, 1) * y + m(1, 2));
  };
  out.reserve(in.size());
  for (const auto& si : in) {
    SampleInstance o = si;
    float before[4];
    if (si.has_mask) {
      const cv::Rect t = tight_roi(si);
      if (!t.area()) continue;
      before[0] = float(t.x), before[1] = float(t.y), before[2] = float(t.x + t.width), before[3] = float(t.y + t.height);
      // Destination bounds of the region (pixel centers at integers), one pixel of margin.
      const cv::Rect r = si.mask.roi;
      double x0 = 1e30, y0 = 1e30, x1 = -1e30, y1 = -1e30;
      for (double cx : {r.x - 0.5, r.x + r.width - 0.5})
        for (double cy : {r.y - 0.5, r.y + r.height - 0.5}) {
          const cv::Point2d p = apply(cx, cy);
          x0 = std::min(x0, p.x), y0 = std::min(y0, p.y), x1 = std::max(x1, p.x), y1 = std::max(y1, p.y);
        }
      const int ix0 = static_cast<int>(std::floor(std::max(x0, -1.0))) - 1, iy0 = static_cast<int>(std::floor(std::max(y0, -1.0))) - 1;
      const int ix1 = static_cast<int>(std::ceil(std::min(x1, double(size.width) + 1))) + 2;
      const int iy1 = static_cast<int>(std::ceil(std::min(y1, double(size.height) + 1))) + 2;
      const cv::Rect dst = cv::Rect(ix0, iy0, std::max(0, ix1 - ix0), std::max(0, iy1 - iy0)) & canvas;
      if (!dst.area()) continue;
      // Local matrix: dst_local = M * (src_local + roi.tl) - dst.tl.
      cv::Matx23d ml = m;
      ml(0, 2) = m(0, 0) * r.x + m(0, 1) * r.y + m(0, 2) - dst.x;
      ml(1, 2) = m(1, 0) * r.x + m(1, 1) * r.y + m(1, 2) - dst.y;
      cv::Mat warped;
      cv::warpAffine(si.mask.mask, warped, cv::Mat(ml), dst.size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar(0));
      o.mask.roi = dst;
      o.mask.mask = warped;
      set_box_from_mask(o);
      if (o.mask.empty()) continue;
    } else {
      std::copy(si.box, si.box + 4, before);
      double x0 = 1e30, y0 = 1e30, x1 = -1e30, y1 = -1e30;
      for (double cx : {double(si.box[0]), double(si.box[2])})
        for (double cy : {double(si.box[1]), double(si.box[3])}) {
          // Box edges are pixel boundaries: map through the pixel-center convention.
          const cv::Point2d p = apply(cx - 0.5, cy - 0.5);
          x0 = std::min(x0, p.x + 0.5), y0 = std::min(y0, p.y + 0.5), x1 = std::max(x1, p.x + 0.5), y1 = std::max(y1, p.y + 0.5);
        }
      x0 = std::clamp(x0, 0.0, double(size.width)), x1 = std::clamp(x1, 0.0, double(size.width));
      y0 = std::clamp(y0, 0.0, double(size.height)), y1 = std::clamp(y1, 0.0, double(size.height));
      if (x1 <= x0 || y1 <= y0) continue;
      o.box[0] = float(x0), o.box[1] = float(y0), o.box[2] = float(x1), o.box[3] = float(y1);
    }
    if (filter && o.is_target) {
      const double w1 = (before[2] - before[0]) * scale, h1 = (before[3] - before[1]) * scale;
      const double w2 = o.box[2] - o.box[0], h2 = o.box[3] - o.box[1];
      const double eps = 1e-16;
      const double ar = std::max(w2 / (h2 + eps), h2 / (w2 + eps));
      const bool ok = w2 > cfg.wh_thr && h2 > cfg.wh_thr && w2 * h2 / (w1 * h1 + eps) > cfg.area_thr && ar < cfg.ar_thr;
      if (!ok) o.is_target = false;
    }
    out.push_back(std::move(o));
  }
  return out;
}

}  // namespace

Work warp_affine(const Work& w, const cv::Matx23d& m, cv::Size size, int pad, bool filter, double scale,
                 const PipelineConfig& cfg) {
  Work out;
  out.image_id = w.image_id;
  out.path = w.path;
  cv::warpAffine(w.image, out.image, cv::Mat(m), size, cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar::all(pad));
  out.instances = warp_instances(w.instances, m, size, filter, scale, cfg);
  return out;
}

Work resize_area(const Work& w, cv::Size size) {
  if (size == w.image.size()) return w;
  Work out;
  out.image_id = w.image_id;
  out.path = w.path;
  // The call the warning system makes (FramePipeline; resize_area_rgb reproduces it bit for bit).
  cv::resize(w.image, out.image, size, 0, 0, cv::INTER_AREA);
  // Pixel edges scale by s: center x maps to (x + 0.5) * s - 0.5.
  const double sx = double(size.width) / w.image.cols, sy = double(size.height) / w.image.rows;
  const cv::Matx23d m(sx, 0, 0.5 * sx - 0.5, 0, sy, 0.5 * sy - 0.5);
  out.instances = warp_instances(w.instances, m, size, /*filter=*/false, 1.0, PipelineConfig{});
  return out;
}

Work crop_resize(const Work& w, int crop, int imgsz, bool letterbox, int pad) {
  const int side = crop > 0 ? crop : imgsz;
  Work c = center_crop(w, side, letterbox, pad);
  if (side == imgsz) return c;
  // Without letterbox a side shorter than the crop stays short: it is scaled by the same factor.
  const auto scaled = [&](int n) { return std::max(1, static_cast<int>(std::lround(double(n) * imgsz / side))); };
  return resize_area(c, cv::Size(scaled(c.image.cols), scaled(c.image.rows)));
}

Work mosaic4(const std::array<Work, 4>& tiles, int s, int xc, int yc, int pad) {
  Work out;
  out.image_id = tiles[0].image_id;
  out.path = tiles[0].path;
  out.image = cv::Mat(2 * s, 2 * s, CV_8UC3, cv::Scalar::all(pad));
  for (int i = 0; i < 4; ++i) {
    const int w = tiles[i].image.cols, h = tiles[i].image.rows;
    int x1a, y1a, x2a, y2a, x1b, y1b, x2b, y2b;
    if (i == 0) {  // top left
      x1a = std::max(xc - w, 0), y1a = std::max(yc - h, 0), x2a = xc, y2a = yc;
      x1b = w - (x2a - x1a), y1b = h - (y2a - y1a), x2b = w, y2b = h;
    } else if (i == 1) {  // top right
      x1a = xc, y1a = std::max(yc - h, 0), x2a = std::min(xc + w, 2 * s), y2a = yc;
      x1b = 0, y1b = h - (y2a - y1a), x2b = std::min(w, x2a - x1a), y2b = h;
    } else if (i == 2) {  // bottom left
      x1a = std::max(xc - w, 0), y1a = yc, x2a = xc, y2a = std::min(2 * s, yc + h);
      x1b = w - (x2a - x1a), y1b = 0, x2b = w, y2b = std::min(y2a - y1a, h);
    } else {  // bottom right
      x1a = xc, y1a = yc, x2a = std::min(xc + w, 2 * s), y2a = std::min(2 * s, yc + h);
      x1b = 0, y1b = 0, x2b = std::min(w, x2a - x1a), y2b = std::min(y2a - y1a, h);
    }
    const cv::Rect a(x1a, y1a, x2a - x1a, y2a - y1a), b(x1b, y1b, x2b - x1b, y2b - y1b);
    if (a.area() <= 0 || b.area() <= 0) continue;
    tiles[i].image(b).copyTo(out.image(a));
    const int padw = x1a - x1b, padh = y1a - y1b;
    auto moved = shift_instances(tiles[i].instances, padw, padh, a);
    for (auto& m : moved) out.instances.push_back(std::move(m));
  }
  return out;
}

Work mixup(const Work& a, const Work& b, double r) {
  CV_Assert(a.image.size() == b.image.size() && a.image.type() == b.image.type());
  Work out;
  out.image_id = a.image_id;
  out.path = a.path;
  cv::addWeighted(a.image, r, b.image, 1.0 - r, 0.0, out.image);
  out.instances = a.instances;
  out.instances.insert(out.instances.end(), b.instances.begin(), b.instances.end());
  return out;
}

Sample finish(Work w, int num_classes) {
  Sample s;
  s.image = w.image;
  s.image_id = w.image_id;
  s.path = w.path;
  for (int c = 0; c < num_classes; ++c) s.class_masks.push_back(cv::Mat::zeros(w.image.rows, w.image.cols, CV_8UC1));
  const cv::Rect canvas(0, 0, w.image.cols, w.image.rows);
  for (auto& si : w.instances) {
    if (si.has_mask) {
      if (!(si.mask.roi & canvas).area()) continue;
      set_box_from_mask(si);
      if (si.mask.empty()) continue;
      if (si.class_id >= 0 && si.class_id < num_classes) {
        cv::Mat dst = s.class_masks[si.class_id](si.mask.roi);
        cv::bitwise_or(dst, si.mask.mask, dst);
      }
    } else if (si.box[2] <= si.box[0] || si.box[3] <= si.box[1]) {
      continue;
    }
    if (si.iscrowd) si.is_target = false;
    if (si.is_target && si.class_id >= 0 && si.class_id < num_classes)
      s.boxes.push_back(Box{si.class_id, si.box[0], si.box[1], si.box[2], si.box[3]});
    s.instances.push_back(std::move(si));
  }
  return s;
}

cv::Matx23d random_affine(Rng& rng, const PipelineConfig& cfg, cv::Size in, cv::Size out, double* scale_out) {
  const double pi = 3.14159265358979323846;
  const double a = rng.uniform(-cfg.degrees, cfg.degrees);
  const double s = rng.uniform(1 - cfg.scale, 1 + cfg.scale);
  const double shx = std::tan(rng.uniform(-cfg.shear, cfg.shear) * pi / 180);
  const double shy = std::tan(rng.uniform(-cfg.shear, cfg.shear) * pi / 180);
  const double tx = rng.uniform(0.5 - cfg.translate, 0.5 + cfg.translate) * out.width;
  const double ty = rng.uniform(0.5 - cfg.translate, 0.5 + cfg.translate) * out.height;
  if (scale_out) *scale_out = s;
  // R: rotation by a (degrees, counter-clockwise as cv2.getRotationMatrix2D) with scale s about 0.
  const double ca = std::cos(a * pi / 180) * s, sa = std::sin(a * pi / 180) * s;
  const cv::Matx33d C(1, 0, -in.width / 2.0, 0, 1, -in.height / 2.0, 0, 0, 1);
  const cv::Matx33d R(ca, sa, 0, -sa, ca, 0, 0, 0, 1);
  const cv::Matx33d S(1, shx, 0, shy, 1, 0, 0, 0, 1);
  const cv::Matx33d T(1, 0, tx, 0, 1, ty, 0, 0, 1);
  const cv::Matx33d M = T * S * R * C;
  return cv::Matx23d(M(0, 0), M(0, 1), M(0, 2), M(1, 0), M(1, 1), M(1, 2));
}

// --- Pipeline --------------------------------------------------------------------------------------

Pipeline::Pipeline(std::shared_ptr<const CocoDataset> dataset, PipelineConfig cfg) : ds_(std::move(dataset)), cfg_(cfg) {
  if (!ds_) throw DataError("Pipeline: no dataset");
  if (cfg_.imgsz <= 0 || cfg_.imgsz % 2 != 0) throw DataError("Pipeline: imgsz must be a positive even number, got " + std::to_string(cfg_.imgsz));
  if (cfg_.crop < 0) throw DataError("Pipeline: crop must be 0 (= imgsz) or positive, got " + std::to_string(cfg_.crop));
  if (cfg_.scale < 0 || cfg_.scale >= 1) throw DataError("Pipeline: scale must be in [0, 1), got " + std::to_string(cfg_.scale));
}

Work Pipeline::load_cropped(size_t index) const {
  return crop_resize(load_work(ds_->images.at(index)), cfg_.crop, cfg_.imgsz, /*letterbox=*/false, cfg_.pad_value);
}

Work Pipeline::single_work(Rng& rng, size_t index) const {
  Work w = crop_resize(load_work(ds_->images.at(index)), cfg_.crop, cfg_.imgsz, /*letterbox=*/true, cfg_.pad_value);
  const cv::Size sz(cfg_.imgsz, cfg_.imgsz);
  double scale = 1;
  const cv::Matx23d m = random_affine(rng, cfg_, sz, sz, &scale);
  if (m == cv::Matx23d(1, 0, 0, 0, 1, 0)) return w;
  return warp_affine(w, m, sz, cfg_.pad_value, /*filter=*/true, scale, cfg_);
}

Work Pipeline::mosaic_work(Rng& rng, size_t index) const {
  const int s = cfg_.imgsz;
  const int yc = static_cast<int>(rng.uniform(s / 2.0, 1.5 * s));
  const int xc = static_cast<int>(rng.uniform(s / 2.0, 1.5 * s));
  std::array<size_t, 4> idx = {index, 0, 0, 0};
  for (int k = 1; k < 4; ++k) idx[k] = static_cast<size_t>(rng.randint(static_cast<int64_t>(size())));
  std::array<Work, 4> tiles;
  for (int k = 0; k < 4; ++k) tiles[k] = load_cropped(idx[k]);
  Work canvas = mosaic4(tiles, s, xc, yc, cfg_.pad_value);
  double scale = 1;
  const cv::Matx23d m = random_affine(rng, cfg_, canvas.image.size(), cv::Size(s, s), &scale);
  return warp_affine(canvas, m, cv::Size(s, s), cfg_.pad_value, /*filter=*/true, scale, cfg_);
}

Sample Pipeline::sample(uint64_t seed, int64_t epoch, size_t index) const {
  return cfg_.augment ? train_sample(seed, epoch, index) : val_sample(index);
}

Sample Pipeline::train_sample(uint64_t seed, int64_t epoch, size_t index) const {
  if (index >= size()) throw DataError("Pipeline: sample index " + std::to_string(index) + " out of range (" + std::to_string(size()) + " images)");
  Rng rng(Rng::mix(seed, epoch, index));
  const bool use_mosaic = rng.uniform() < cfg_.mosaic;
  Work w = use_mosaic ? mosaic_work(rng, index) : single_work(rng, index);
  if (rng.uniform() < cfg_.mixup) {
    const size_t j = static_cast<size_t>(rng.randint(static_cast<int64_t>(size())));
    Work w2 = use_mosaic ? mosaic_work(rng, j) : single_work(rng, j);
    w = mixup(w, w2, rng.beta(32, 32));
  }
  // Drawn whether or not HSV is on, so that turning it on or off changes no geometry.
  const double gh = rng.uniform(-1, 1) * cfg_.hsv_h + 1;
  const double gs = rng.uniform(-1, 1) * cfg_.hsv_s + 1;
  const double gv = rng.uniform(-1, 1) * cfg_.hsv_v + 1;
  if (cfg_.hsv_h || cfg_.hsv_s || cfg_.hsv_v) hsv_apply(w.image, gh, gs, gv);
  if (rng.uniform() < cfg_.flipud) w = flip_ud(w);
  if (rng.uniform() < cfg_.fliplr) w = flip_lr(w);
  // last, and drawn only when on: randconv = 0 leaves every sample as it was
  if (cfg_.randconv > 0 && rng.uniform() < cfg_.randconv) randconv_random(w.image, rng);
  return finish(std::move(w), num_classes());
}

Sample Pipeline::val_sample(size_t index) const {
  if (index >= size()) throw DataError("Pipeline: sample index " + std::to_string(index) + " out of range (" + std::to_string(size()) + " images)");
  Work w = crop_resize(load_work(ds_->images[index]), cfg_.crop, cfg_.imgsz, /*letterbox=*/true, cfg_.pad_value);
  return finish(std::move(w), num_classes());
}

// --- drawing ---------------------------------------------------------------------------------------

cv::Mat draw_sample(const Sample& s, const std::vector<std::string>& class_names) {
  static const cv::Scalar palette[] = {{255, 140, 0}, {0, 200, 255}, {60, 220, 60}, {255, 60, 200},
                                       {255, 255, 0}, {160, 90, 255}, {255, 80, 80}, {0, 120, 255}};
  cv::Mat out = s.image.clone();
  for (size_t c = 0; c < s.class_masks.size(); ++c) {
    cv::Mat colour(out.size(), CV_8UC3, palette[c % 8]), blended;
    cv::addWeighted(out, 0.55, colour, 0.45, 0, blended);
    cv::Mat m = s.class_masks[c] > 0;
    blended.copyTo(out, m);
    std::vector<std::vector<cv::Point>> contours;
    cv::findContours(m, contours, cv::RETR_LIST, cv::CHAIN_APPROX_SIMPLE);
    cv::drawContours(out, contours, -1, palette[c % 8], 1, cv::LINE_8);
  }
  for (const auto& si : s.instances) {
    const cv::Scalar col = palette[std::max(si.class_id, 0) % 8];
    const cv::Point p1(static_cast<int>(std::lround(si.box[0])), static_cast<int>(std::lround(si.box[1])));
    const cv::Point p2(static_cast<int>(std::lround(si.box[2])) - 1, static_cast<int>(std::lround(si.box[3])) - 1);
    std::string label = si.class_id >= 0 && si.class_id < int(class_names.size()) ? class_names[si.class_id] : "?";
    if (si.iscrowd) label += " (crowd)";
    else if (!si.is_target) label += " (no box)";
    if (si.is_target) {
      cv::rectangle(out, p1, p2, col, 2);
    } else {  // dashed: not a detection target
      for (int x = p1.x; x < p2.x; x += 8) {
        cv::line(out, {x, p1.y}, {std::min(x + 4, p2.x), p1.y}, col, 1);
        cv::line(out, {x, p2.y}, {std::min(x + 4, p2.x), p2.y}, col, 1);
      }
      for (int y = p1.y; y < p2.y; y += 8) {
        cv::line(out, {p1.x, y}, {p1.x, std::min(y + 4, p2.y)}, col, 1);
        cv::line(out, {p2.x, y}, {p2.x, std::min(y + 4, p2.y)}, col, 1);
      }
    }
    int base = 0;
    const cv::Size ts = cv::getTextSize(label, cv::FONT_HERSHEY_SIMPLEX, 0.45, 1, &base);
    const cv::Point org(std::max(p1.x, 0), std::max(p1.y - 3, ts.height + 2));
    cv::rectangle(out, org + cv::Point(-1, -ts.height - 2), org + cv::Point(ts.width + 1, base), col, cv::FILLED);
    cv::putText(out, label, org, cv::FONT_HERSHEY_SIMPLEX, 0.45, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
  }
  return out;
}

}  // namespace aerolite::data
