#include "aerolite/synth/geometry.h"

#include <algorithm>
#include <cmath>

namespace aerolite::synth {

double polygon_signed_area(const Poly& p) {
  double a = 0;
  const size_t n = p.size();
  for (size_t i = 0; i < n; ++i) {
    const Pt& u = p[i];
    const Pt& v = p[(i + 1) % n];
    a += u.x * v.y - v.x * u.y;
  }
  return 0.5 * a;
}

static double cross(const Pt& o, const Pt& a, const Pt& b) {
  return (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x);
}

Poly convex_hull(Poly pts) {
  std::sort(pts.begin(), pts.end(), [](const Pt& a, const Pt& b) {
    return a.x < b.x || (a.x == b.x && a.y < b.y);
  });
  pts.erase(std::unique(pts.begin(), pts.end()), pts.end());
  if (pts.size() < 3) return pts;
  Poly h(2 * pts.size());
  size_t k = 0;
  for (size_t i = 0; i < pts.size(); ++i) {
    while (k >= 2 && cross(h[k - 2], h[k - 1], pts[i]) <= 0) --k;
    h[k++] = pts[i];
  }
  for (size_t i = pts.size() - 1, t = k + 1; i > 0; --i) {
    while (k >= t && cross(h[k - 2], h[k - 1], pts[i - 1]) <= 0) --k;
    h[k++] = pts[i - 1];
  }
  h.resize(k - 1);
  return h;
}

namespace {
template <class Inside, class Intersect>
Poly clip_edge(const Poly& in, Inside inside, Intersect isect) {
  Poly out;
  const size_t n = in.size();
  if (n == 0) return out;
  out.reserve(n + 4);
  for (size_t i = 0; i < n; ++i) {
    const Pt& cur = in[i];
    const Pt& prev = in[(i + n - 1) % n];
    const bool ci = inside(cur), pi = inside(prev);
    if (ci) {
      if (!pi) out.push_back(isect(prev, cur));
      out.push_back(cur);
    } else if (pi) {
      out.push_back(isect(prev, cur));
    }
  }
  return out;
}
}  // namespace

Poly clip_rect(const Poly& p, double x0, double y0, double x1, double y1) {
  Poly r = p;
  auto ix = [](double x) {
    return [x](const Pt& a, const Pt& b) {
      const double t = (x - a.x) / (b.x - a.x);
      return Pt(x, a.y + t * (b.y - a.y));
    };
  };
  auto iy = [](double y) {
    return [y](const Pt& a, const Pt& b) {
      const double t = (y - a.y) / (b.y - a.y);
      return Pt(a.x + t * (b.x - a.x), y);
    };
  };
  r = clip_edge(r, [x0](const Pt& q) { return q.x >= x0; }, ix(x0));
  r = clip_edge(r, [x1](const Pt& q) { return q.x <= x1; }, ix(x1));
  r = clip_edge(r, [y0](const Pt& q) { return q.y >= y0; }, iy(y0));
  r = clip_edge(r, [y1](const Pt& q) { return q.y <= y1; }, iy(y1));
  return r;
}

Poly clip_convex(const Poly& subject, const Poly& clip) {
  Poly r = subject;
  const size_t n = clip.size();
  if (n < 3) return {};
  const double orient = polygon_signed_area(clip) >= 0 ? 1.0 : -1.0;
  for (size_t i = 0; i < n && !r.empty(); ++i) {
    const Pt a = clip[i], b = clip[(i + 1) % n];
    auto inside = [&](const Pt& q) { return orient * cross(a, b, q) >= 0; };
    auto isect = [&](const Pt& p, const Pt& q) {
      const double d1 = cross(a, b, p), d2 = cross(a, b, q);
      const double t = d1 / (d1 - d2);
      return Pt(p.x + t * (q.x - p.x), p.y + t * (q.y - p.y));
    };
    r = clip_edge(r, inside, isect);
  }
  return r;
}

std::vector<Vec3> clip_near(const std::vector<Vec3>& p, double zmin) {
  std::vector<Vec3> out;
  const size_t n = p.size();
  out.reserve(n + 2);
  for (size_t i = 0; i < n; ++i) {
    const Vec3& cur = p[i];
    const Vec3& prev = p[(i + n - 1) % n];
    const bool ci = cur[2] >= zmin, pi = prev[2] >= zmin;
    auto isect = [&]() {
      const double t = (zmin - prev[2]) / (cur[2] - prev[2]);
      return prev + t * (cur - prev);
    };
    if (ci) {
      if (!pi) out.push_back(isect());
      out.push_back(cur);
    } else if (pi) {
      out.push_back(isect());
    }
  }
  return out;
}

cv::Rect2d polygon_bounds(const Poly& p) {
  if (p.empty()) return {};
  double x0 = p[0].x, x1 = p[0].x, y0 = p[0].y, y1 = p[0].y;
  for (const Pt& q : p) {
    x0 = std::min(x0, q.x);
    x1 = std::max(x1, q.x);
    y0 = std::min(y0, q.y);
    y1 = std::max(y1, q.y);
  }
  return {x0, y0, x1 - x0, y1 - y0};
}

double min_edge(const Poly& p) {
  double m = 1e300;
  for (size_t i = 0; i < p.size(); ++i) {
    const Pt d = p[(i + 1) % p.size()] - p[i];
    m = std::min(m, std::sqrt(d.dot(d)));
  }
  return p.empty() ? 0 : m;
}

bool point_in_polygon(const Poly& p, Pt q) {
  bool in = false;
  for (size_t i = 0, j = p.size() - 1; i < p.size(); j = i++) {
    if (((p[i].y > q.y) != (p[j].y > q.y)) &&
        (q.x < (p[j].x - p[i].x) * (q.y - p[i].y) / (p[j].y - p[i].y) + p[i].x))
      in = !in;
  }
  return in;
}

Poly simplify_polygon(const Poly& p, double eps) {
  Poly r;
  for (const Pt& q : p) {
    if (!r.empty() && std::abs(r.back().x - q.x) <= eps && std::abs(r.back().y - q.y) <= eps) continue;
    r.push_back(q);
  }
  while (r.size() > 1 && std::abs(r.back().x - r.front().x) <= eps && std::abs(r.back().y - r.front().y) <= eps)
    r.pop_back();
  // Drop collinear vertices.
  bool changed = true;
  while (changed && r.size() >= 3) {
    changed = false;
    for (size_t i = 0; i < r.size(); ++i) {
      const Pt& a = r[(i + r.size() - 1) % r.size()];
      const Pt& b = r[i];
      const Pt& c = r[(i + 1) % r.size()];
      if (std::abs(cross(a, b, c)) <= eps * std::max(1.0, std::abs(b.x) + std::abs(b.y))) {
        r.erase(r.begin() + static_cast<long>(i));
        changed = true;
        break;
      }
    }
  }
  return r;
}

double convex_overlap_area(const Poly& a, const Poly& b) {
  if (a.size() < 3 || b.size() < 3) return 0;
  const cv::Rect2d ra = polygon_bounds(a), rb = polygon_bounds(b);
  if ((ra & rb).area() <= 0) return 0;
  return polygon_area(clip_convex(a, b));
}

Poly rect_corners(Pt c, double length, double width, double yaw) {
  const double ca = std::cos(yaw), sa = std::sin(yaw);
  const Pt ax(ca, sa), ay(-sa, ca);
  const double hl = 0.5 * length, hw = 0.5 * width;
  return {c - hl * ax - hw * ay, c + hl * ax - hw * ay, c + hl * ax + hw * ay, c - hl * ax + hw * ay};
}

double point_segment_distance(Pt q, Pt a, Pt b) {
  const Pt ab = b - a;
  const double L2 = ab.dot(ab);
  double t = L2 > 0 ? (q - a).dot(ab) / L2 : 0;
  t = std::max(0.0, std::min(1.0, t));
  const Pt d = q - (a + t * ab);
  return std::sqrt(d.dot(d));
}

}  // namespace aerolite::synth
