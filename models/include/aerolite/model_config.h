// AeroLite-MDNet model configuration (models/aerolite-mdnet.json is the paper's model).
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace aerolite {

struct ModelConfig {
  std::string name = "aerolite-mdnet";
  int nc = 3;
  std::vector<std::string> names{"nest", "qrcode", "house"};
  double width_multiple = 0.5;
  double depth_multiple = 0.33;
  // Per level (P3, P4, P5): three (w, h) anchor pairs in pixels.
  std::array<std::array<double, 6>, 3> anchors{{{10, 13, 16, 30, 33, 23},
                                                {30, 61, 62, 45, 59, 119},
                                                {116, 90, 156, 198, 373, 326}}};
  int imgsz = 640;
  bool sca = true;        // SCA_C3 (channel + spatial attention) instead of C3
  bool ca = true;         // channel attention after the stem conv
  bool seg = true;        // segmentation head
  bool dcn = true;        // deformable downsampling instead of Conv(3, s2)
  bool modulated = true;  // DCNv2 (offsets + mask) instead of DCNv1 (offsets only)

  // YOLOv5 scaling: channels ceil(base * width / 8) * 8 for base (64,128,256,512,1024);
  // repeats max(round(base * depth), 1) for base (3,6,9,3).
  std::array<int64_t, 5> channels() const;
  std::array<int64_t, 4> repeats() const;

  // Parse and validate; errors name `source` and the offending key.
  static ModelConfig from_json_text(const std::string& text, const std::string& source);
  static ModelConfig load(const std::string& path);
  std::string to_json_text() const;
  // A short tag such as "sca1_ca1_seg1_dcn1_mod1".
  std::string variant_tag() const;
};

}  // namespace aerolite
