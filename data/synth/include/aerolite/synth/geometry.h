// Small geometry helpers: 3D vectors (cv::Vec3d), 2D polygons (cv::Point2d), clipping, hulls.
#pragma once

#include <opencv2/core.hpp>

#include <vector>

namespace aerolite::synth {

using Vec3 = cv::Vec3d;
using Pt = cv::Point2d;
using Poly = std::vector<Pt>;

constexpr double kPi = 3.14159265358979323846;
inline double deg2rad(double d) { return d * kPi / 180.0; }
inline double rad2deg(double r) { return r * 180.0 / kPi; }

// Signed area (positive for counter-clockwise in a y-up frame, i.e. clockwise on screen).
double polygon_signed_area(const Poly& p);
inline double polygon_area(const Poly& p) { return std::abs(polygon_signed_area(p)); }

// Convex hull (Andrew's monotone chain), counter-clockwise in the x-right/y-up sense; collinear
// points dropped. Deterministic for a given input order-independent point set.
Poly convex_hull(Poly pts);

// Sutherland-Hodgman clip of a polygon against the axis-aligned rectangle [x0,x1]x[y0,y1].
Poly clip_rect(const Poly& p, double x0, double y0, double x1, double y1);

// Sutherland-Hodgman clip of a convex polygon against another convex polygon (the clip polygon
// must be convex; either orientation).
Poly clip_convex(const Poly& subject, const Poly& clip);

// Clip a 3D polygon (camera coordinates) against the plane z = zmin, keeping z >= zmin.
std::vector<Vec3> clip_near(const std::vector<Vec3>& p, double zmin);

// Axis-aligned bounds of a polygon: x0, y0, x1, y1.
cv::Rect2d polygon_bounds(const Poly& p);

// Shortest edge length of a polygon.
double min_edge(const Poly& p);

bool point_in_polygon(const Poly& p, Pt q);

// Removes consecutive duplicates (within eps) and collinear points of a polygon.
Poly simplify_polygon(const Poly& p, double eps = 1e-9);

// Area of the intersection of two convex polygons.
double convex_overlap_area(const Poly& a, const Poly& b);

// Rotated rectangle corners (counter-clockwise in the world x-east/y-north frame).
Poly rect_corners(Pt center, double length, double width, double yaw);

// Distance from point q to segment ab.
double point_segment_distance(Pt q, Pt a, Pt b);

}  // namespace aerolite::synth
