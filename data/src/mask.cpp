// COCO RLE and polygon rasterisation with the COCO API's semantics (see mask.h).
#include "aerolite/data/mask.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <stdexcept>

#include <opencv2/imgproc.hpp>

namespace aerolite::data {

int64_t RegionMask::area() const { return empty() ? 0 : cv::countNonZero(mask); }

namespace {

// Vertex coordinate on the 5x grid, rounded the way the COCO API does (add .5, truncate toward 0).
// Clamped first so that absurd coordinates cannot overflow.
int grid_coord(double v, double scale) {
  v = std::clamp(v, -1.0e5, 1.0e5);  // images up to 100k px; far-out garbage stays cheap
  return static_cast<int>(scale * v + 0.5);
}

}  // namespace

Rle rle_from_polygon(const std::vector<float>& xy, int height, int width) {
  Rle out;
  out.height = height;
  out.width = width;
  const uint64_t total = static_cast<uint64_t>(height) * static_cast<uint64_t>(width);
  const size_t k = xy.size() / 2;
  if (k == 0 || height <= 0 || width <= 0) {
    out.counts = {static_cast<uint32_t>(total)};
    return out;
  }
  const double scale = 5.0;
  std::vector<int> vx(k + 1), vy(k + 1);
  for (size_t j = 0; j < k; ++j) {
    vx[j] = grid_coord(xy[2 * j], scale);
    vy[j] = grid_coord(xy[2 * j + 1], scale);
  }
  vx[k] = vx[0];
  vy[k] = vy[0];

  // Trace every edge densely on the 5x grid (one point per step along the major axis).
  std::vector<int> u, v;
  size_t npts = 0;
  for (size_t j = 0; j < k; ++j)
    npts += static_cast<size_t>(std::max(std::abs(vx[j] - vx[j + 1]), std::abs(vy[j] - vy[j + 1]))) + 1;
  u.reserve(npts);
  v.reserve(npts);
  for (size_t j = 0; j < k; ++j) {
    int xs = vx[j], xe = vx[j + 1], ys = vy[j], ye = vy[j + 1];
    const int dx = std::abs(xe - xs), dy = std::abs(ys - ye);
    const bool flip = (dx >= dy && xs > xe) || (dx < dy && ys > ye);
    if (flip) {
      std::swap(xs, xe);
      std::swap(ys, ye);
    }
    if (dx >= dy) {
      const double s = dx == 0 ? 0.0 : static_cast<double>(ye - ys) / dx;
      for (int d = 0; d <= dx; ++d) {
        const int t = flip ? dx - d : d;
        u.push_back(t + xs);
        v.push_back(static_cast<int>(ys + s * t + 0.5));
      }
    } else {
      const double s = static_cast<double>(xe - xs) / dy;
      for (int d = 0; d <= dy; ++d) {
        const int t = flip ? dy - d : d;
        v.push_back(t + ys);
        u.push_back(static_cast<int>(xs + s * t + 0.5));
      }
    }
  }

  // Where the boundary crosses a pixel column's sampling line, record the first row inside.
  std::vector<uint64_t> starts;
  starts.reserve(u.size() / 4 + 2);
  for (size_t j = 1; j < u.size(); ++j) {
    if (u[j] == u[j - 1]) continue;
    double xd = static_cast<double>(u[j] < u[j - 1] ? u[j] : u[j] - 1);
    xd = (xd + 0.5) / scale - 0.5;
    if (std::floor(xd) != xd || xd < 0 || xd > width - 1) continue;
    double yd = static_cast<double>(std::min(v[j], v[j - 1]));
    yd = (yd + 0.5) / scale - 0.5;
    yd = std::ceil(std::clamp(yd, 0.0, static_cast<double>(height)));
    starts.push_back(static_cast<uint64_t>(xd) * height + static_cast<uint64_t>(yd));
  }
  starts.push_back(total);
  std::sort(starts.begin(), starts.end());
  // Differences are the run lengths; a zero run merges its neighbours.
  uint64_t prev = 0;
  for (auto& s : starts) {
    const uint64_t t = s;
    s -= prev;
    prev = t;
  }
  out.counts.reserve(starts.size());
  size_t j = 0;
  out.counts.push_back(static_cast<uint32_t>(starts[j++]));
  while (j < starts.size()) {
    if (starts[j] > 0) {
      out.counts.push_back(static_cast<uint32_t>(starts[j++]));
    } else {
      ++j;
      if (j < starts.size()) out.counts.back() += static_cast<uint32_t>(starts[j++]);
    }
  }
  return out;
}

Rle rle_from_mask(const cv::Mat& mask) {
  CV_Assert(mask.type() == CV_8UC1);
  Rle out;
  out.height = mask.rows;
  out.width = mask.cols;
  uint8_t p = 0;
  uint32_t c = 0;
  for (int x = 0; x < mask.cols; ++x)
    for (int y = 0; y < mask.rows; ++y) {
      const uint8_t b = mask.at<uint8_t>(y, x) ? 1 : 0;
      if (b != p) {
        out.counts.push_back(c);
        c = 0;
        p = b;
      }
      ++c;
    }
  out.counts.push_back(c);
  return out;
}

uint64_t rle_area(const Rle& rle) {
  uint64_t a = 0;
  for (size_t j = 1; j < rle.counts.size(); j += 2) a += rle.counts[j];
  return a;
}

uint64_t rle_total(const Rle& rle) {
  uint64_t a = 0;
  for (uint32_t c : rle.counts) a += c;
  return a;
}

cv::Rect rle_bbox(const Rle& rle) {
  const uint64_t h = static_cast<uint64_t>(rle.height);
  if (h == 0 || rle.width <= 0) return {};
  uint64_t pos = 0;
  int64_t xs = rle.width, xe = -1, ys = rle.height, ye = -1;
  const uint64_t total = h * static_cast<uint64_t>(rle.width);
  for (size_t j = 0; j < rle.counts.size(); ++j) {
    const uint64_t c = rle.counts[j];
    if (j % 2 == 1 && c > 0) {
      const uint64_t a = pos, b = std::min(pos + c, total) - 1;  // inclusive
      if (a >= total) break;
      const int64_t xa = static_cast<int64_t>(a / h), xb = static_cast<int64_t>(b / h);
      xs = std::min(xs, xa);
      xe = std::max(xe, xb);
      if (xa != xb) {
        ys = 0;
        ye = rle.height - 1;
      } else {
        ys = std::min<int64_t>(ys, static_cast<int64_t>(a % h));
        ye = std::max<int64_t>(ye, static_cast<int64_t>(b % h));
      }
    }
    pos += c;
  }
  if (xe < 0) return {};
  return cv::Rect(static_cast<int>(xs), static_cast<int>(ys), static_cast<int>(xe - xs + 1),
                  static_cast<int>(ye - ys + 1));
}

void rle_paint(const Rle& rle, cv::Mat& dst, cv::Rect dst_roi) {
  CV_Assert(dst.type() == CV_8UC1 && dst.rows == dst_roi.height && dst.cols == dst_roi.width);
  const uint64_t h = static_cast<uint64_t>(rle.height);
  if (h == 0 || rle.width <= 0) return;
  const uint64_t total = h * static_cast<uint64_t>(rle.width);
  const cv::Rect img(0, 0, rle.width, rle.height);
  const cv::Rect r = dst_roi & img;
  if (r.area() == 0) return;
  uint64_t pos = 0;
  for (size_t j = 0; j < rle.counts.size() && pos < total; ++j) {
    const uint64_t c = rle.counts[j];
    if (j % 2 == 1 && c > 0) {
      uint64_t a = pos;
      const uint64_t end = std::min(pos + c, total);
      while (a < end) {
        const int x = static_cast<int>(a / h);
        const int y0 = static_cast<int>(a % h);
        const uint64_t col_end = std::min<uint64_t>(end, (static_cast<uint64_t>(x) + 1) * h);
        const int y1 = static_cast<int>(col_end - static_cast<uint64_t>(x) * h);  // exclusive
        if (x >= r.x && x < r.x + r.width) {
          const int ya = std::max(y0, r.y), yb = std::min(y1, r.y + r.height);
          for (int y = ya; y < yb; ++y) dst.at<uint8_t>(y - dst_roi.y, x - dst_roi.x) = 1;
        }
        a = col_end;
      }
    }
    pos += c;
  }
}

cv::Mat rle_to_mask(const Rle& rle) {
  cv::Mat m = cv::Mat::zeros(std::max(rle.height, 0), std::max(rle.width, 0), CV_8UC1);
  rle_paint(rle, m, cv::Rect(0, 0, m.cols, m.rows));
  return m;
}

RegionMask rle_to_region(const Rle& rle) {
  RegionMask r;
  r.roi = rle_bbox(rle);
  if (r.roi.area() == 0) {
    r.roi = cv::Rect();
    return r;
  }
  r.mask = cv::Mat::zeros(r.roi.height, r.roi.width, CV_8UC1);
  rle_paint(rle, r.mask, r.roi);
  return r;
}

std::string rle_to_string(const Rle& rle) {
  std::string s;
  const auto& c = rle.counts;
  for (size_t i = 0; i < c.size(); ++i) {
    int64_t x = static_cast<int64_t>(c[i]);
    if (i > 2) x -= static_cast<int64_t>(c[i - 2]);
    bool more = true;
    while (more) {
      char ch = static_cast<char>(x & 0x1f);
      x >>= 5;  // arithmetic shift: the sign propagates
      more = (ch & 0x10) ? x != -1 : x != 0;
      if (more) ch |= 0x20;
      s.push_back(static_cast<char>(ch + 48));
    }
  }
  return s;
}

Rle rle_from_string(const std::string& str, int height, int width) {
  Rle out;
  out.height = height;
  out.width = width;
  size_t p = 0;
  while (p < str.size()) {
    int64_t x = 0;
    int k = 0;
    bool more = true;
    while (more) {
      if (p >= str.size()) throw std::invalid_argument("compressed RLE string ends inside a count");
      const int c = static_cast<unsigned char>(str[p]) - 48;
      if (c < 0 || c > 63)
        throw std::invalid_argument(std::string("compressed RLE string has an invalid character '") + str[p] +
                                    "' at position " + std::to_string(p));
      if (k >= 12) throw std::invalid_argument("compressed RLE string has a count that is too long");
      x |= static_cast<int64_t>(c & 0x1f) << (5 * k);
      more = (c & 0x20) != 0;
      ++p;
      ++k;
      if (!more && (c & 0x10)) x |= static_cast<int64_t>(-1) * (int64_t(1) << (5 * k));  // sign-extend
    }
    const size_t m = out.counts.size();
    if (m > 2) x += static_cast<int64_t>(out.counts[m - 2]);
    if (x < 0 || x > static_cast<int64_t>(UINT32_MAX))
      throw std::invalid_argument("compressed RLE string decodes to an invalid count " + std::to_string(x) +
                                  " (count " + std::to_string(m) + ")");
    out.counts.push_back(static_cast<uint32_t>(x));
  }
  return out;
}

cv::Rect mask_bbox(const cv::Mat& mask) {
  CV_Assert(mask.type() == CV_8UC1);
  int x0 = mask.cols, x1 = -1, y0 = mask.rows, y1 = -1;
  for (int y = 0; y < mask.rows; ++y) {
    const uint8_t* row = mask.ptr<uint8_t>(y);
    int first = -1, last = -1;
    for (int x = 0; x < mask.cols; ++x)
      if (row[x]) {
        first = x;
        break;
      }
    if (first < 0) continue;
    for (int x = mask.cols - 1; x >= first; --x)
      if (row[x]) {
        last = x;
        break;
      }
    if (y0 > y) y0 = y;
    y1 = y;
    x0 = std::min(x0, first);
    x1 = std::max(x1, last);
  }
  if (x1 < 0) return {};
  return cv::Rect(x0, y0, x1 - x0 + 1, y1 - y0 + 1);
}

}  // namespace aerolite::data
