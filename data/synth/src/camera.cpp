#include "aerolite/synth/camera.h"

#include <cmath>

namespace aerolite::synth {

Intrinsics Intrinsics::from_hfov(int width, int height, double hfov_deg) {
  Intrinsics k;
  k.width = width;
  k.height = height;
  k.fx = k.fy = 0.5 * width / std::tan(0.5 * deg2rad(hfov_deg));
  k.cx = 0.5 * width;
  k.cy = 0.5 * height;
  return k;
}

double Intrinsics::hfov_deg() const { return rad2deg(2.0 * std::atan(0.5 * width / fx)); }
double Intrinsics::vfov_deg() const { return rad2deg(2.0 * std::atan(0.5 * height / fy)); }

static cv::Matx33d rot_x(double a) {
  const double c = std::cos(a), s = std::sin(a);
  return {1, 0, 0, 0, c, -s, 0, s, c};
}
static cv::Matx33d rot_y(double a) {
  const double c = std::cos(a), s = std::sin(a);
  return {c, 0, s, 0, 1, 0, -s, 0, c};
}
static cv::Matx33d rot_z(double a) {
  const double c = std::cos(a), s = std::sin(a);
  return {c, -s, 0, s, c, 0, 0, 0, 1};
}

Pose Pose::from_ypr(const Vec3& C, double yaw, double pitch, double roll) {
  Pose p;
  p.C = C;
  p.yaw = yaw;
  p.pitch = pitch;
  p.roll = roll;
  const cv::Matx33d B(1, 0, 0, 0, -1, 0, 0, 0, -1);
  // rot_x(pitch) turns the camera z axis towards camera -y (the image top), rot_y(roll) towards +x.
  p.R = rot_z(yaw) * B * rot_x(pitch) * rot_y(roll);
  return p;
}

bool Camera::project(const Vec3& Pw, Pt& uv) const {
  const Vec3 c = to_camera(Pw);
  if (c[2] <= 1e-9) return false;
  uv = image_of_camera_point(c);
  return true;
}

Vec3 Camera::ray(double u, double v) const {
  const Vec3 d((u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0);
  return pose.R * d;
}

bool Camera::hit_plane_z(double u, double v, double z, Vec3& P) const {
  const Vec3 d = ray(u, v);
  if (std::abs(d[2]) < 1e-12) return false;
  const double t = (z - pose.C[2]) / d[2];
  if (t <= 0) return false;
  P = pose.C + t * d;
  return true;
}

cv::Matx33d Camera::plane_homography(const Vec3& O, const Vec3& du, const Vec3& dv) const {
  const cv::Matx33d Rt = pose.R.t();
  const Vec3 a = Rt * du, b = Rt * dv, c = Rt * (O - pose.C);
  const cv::Matx33d M(a[0], b[0], c[0], a[1], b[1], c[1], a[2], b[2], c[2]);
  const cv::Matx33d Km(K.fx, 0, K.cx, 0, K.fy, K.cy, 0, 0, 1);
  return Km * M;
}

bool Camera::footprint(double z, std::vector<Vec3>& corners) const {
  corners.clear();
  const double us[4] = {0, static_cast<double>(K.width), static_cast<double>(K.width), 0};
  const double vs[4] = {0, 0, static_cast<double>(K.height), static_cast<double>(K.height)};
  for (int i = 0; i < 4; ++i) {
    Vec3 P;
    if (!hit_plane_z(us[i], vs[i], z, P)) return false;
    corners.push_back(P);
  }
  return true;
}

}  // namespace aerolite::synth
