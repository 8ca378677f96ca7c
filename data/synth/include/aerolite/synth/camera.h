// Pinhole camera looking down on the scene.
//
// World frame: x east, y north, z up, metres; the ground is z = 0.
// Camera frame: x to the image right, y to the image bottom, z along the optical axis.
// Pixel coordinates are continuous: the image spans [0, width] x [0, height] and pixel (i, j)
// covers [i, i+1) x [j, j+1) (the COCO convention). The principal point is the image centre
// (cx, cy) = (width/2, height/2), so the "vision centre" of the warning algorithm is the pixel the
// optical axis goes through.
//
// Attitude: R = Rz(yaw) * B * Rx(pitch) * Ry(roll) maps camera to world, where B is the nadir
// camera (x east, y south, z down). yaw = 0 shows north at the top of the image; positive yaw
// turns the camera counter-clockwise seen from above (the scene turns clockwise in the image).
// pitch tilts the optical axis towards the image top (forward), roll towards the image right.
#pragma once

#include "aerolite/synth/geometry.h"

#include <opencv2/core.hpp>

namespace aerolite::synth {

struct Intrinsics {
  int width = 0, height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;
  static Intrinsics from_hfov(int width, int height, double hfov_deg);
  double hfov_deg() const;
  double vfov_deg() const;
};

struct Pose {
  Vec3 C{0, 0, 0};              // camera centre in the world
  cv::Matx33d R = cv::Matx33d::eye();  // camera-to-world rotation (columns: camera axes in world)
  double yaw = 0, pitch = 0, roll = 0;  // radians, as used to build R
  static Pose from_ypr(const Vec3& C, double yaw, double pitch, double roll);
};

struct Camera {
  Intrinsics K;
  Pose pose;

  Vec3 to_camera(const Vec3& Pw) const { return pose.R.t() * (Pw - pose.C); }
  Pt image_of_camera_point(const Vec3& Pc) const {
    return {K.fx * Pc[0] / Pc[2] + K.cx, K.fy * Pc[1] / Pc[2] + K.cy};
  }
  // Projects a world point; false when it is not in front of the camera.
  bool project(const Vec3& Pw, Pt& uv) const;
  // World direction of the ray through continuous pixel (u, v) (unnormalised, camera z = 1).
  Vec3 ray(double u, double v) const;
  Vec3 axis() const { return Vec3(pose.R(0, 2), pose.R(1, 2), pose.R(2, 2)); }
  // Intersection of the ray through (u, v) with the horizontal plane z; false if none in front.
  bool hit_plane_z(double u, double v, double z, Vec3& P) const;
  // Where the optical axis meets the plane z (the image centre's ground point).
  bool axis_hit(double z, Vec3& P) const { return hit_plane_z(K.cx, K.cy, z, P); }
  // Homography from plane coordinates (s, t) of P = O + s*du + t*dv to continuous pixels.
  cv::Matx33d plane_homography(const Vec3& O, const Vec3& du, const Vec3& dv) const;
  // Footprint of the image on the plane z (the four image corners, order TL, TR, BR, BL).
  bool footprint(double z, std::vector<Vec3>& corners) const;
  // Ground sampling distance (metres per pixel) at depth d along the axis.
  double gsd(double depth) const { return depth / K.fx; }
};

}  // namespace aerolite::synth
