// Decoding and NMS of the detection head (YOLOv5 semantics, SPEC section 1).
#include <catch2/catch.hpp>
#include <cmath>

#include "aerolite/postprocess.h"

using namespace aerolite;

namespace {
float logit(float p) { return std::log(p / (1 - p)); }
// Raw maps for imgsz 64 (8x8, 4x4, 2x2), everything "off" (very negative logits).
std::vector<nn::Tensor> empty_maps(int nc) {
  std::vector<nn::Tensor> m;
  for (int64_t s : {8, 16, 32}) m.push_back(nn::Tensor::full({1, 3 * (5 + nc), 64 / s, 64 / s}, -20.0));
  return m;
}
// Set anchor a at cell (y,x) of level i: sigmoid outputs sx, sy, sw, sh, obj, class probs.
void set(std::vector<nn::Tensor>& m, int i, int a, int y, int x, std::array<float, 5> v, std::vector<float> cls) {
  const int nc = static_cast<int>(cls.size()), no = 5 + nc;
  nn::Tensor& t = m[i];
  const int64_t nx = t.size(3), hw = t.size(2) * nx;
  float* p = t.data<float>() + a * no * hw + y * nx + x;
  for (int j = 0; j < 5; ++j) p[j * hw] = logit(v[j]);
  for (int c = 0; c < nc; ++c) p[(5 + c) * hw] = logit(cls[c]);
}
}  // namespace

TEST_CASE("decoding follows YOLOv5: xy = (2s - 0.5 + cell) * stride - wh = (2s)^2 * anchor", "[postprocess]") {
  ModelConfig cfg;
  auto m = empty_maps(3);
  // Level 0 (stride 8), anchor 1 (16x30), cell (y=2, x=3); sigmoid(xy) = 0.5 -> offset 0.5; sigmoid(wh) = 0.5 -> 1x anchor.
  set(m, 0, 1, 2, 3, {0.5f, 0.75f, 0.5f, 0.25f, 0.9f}, {0.1f, 0.8f, 0.2f});
  auto d = postprocess(m, cfg, NmsConfig{});
  REQUIRE(d.size() == 1);
  REQUIRE(d[0].size() == 1);
  const Detection& k = d[0][0];
  CHECK(k.cls == 1);
  CHECK(k.score == Approx(0.9f * 0.8f));
  const float cx = (2 * 0.5f - 0.5f + 3) * 8, cy = (2 * 0.75f - 0.5f + 2) * 8, w = 16, h = 0.25f * 30;
  CHECK(k.x1 == Approx(cx - w / 2));
  CHECK(k.x2 == Approx(cx + w / 2));
  CHECK(k.y1 == Approx(cy - h / 2));
  CHECK(k.y2 == Approx(cy + h / 2));
}

TEST_CASE("class-aware NMS - confidence threshold - multi-label and max_det", "[postprocess]") {
  ModelConfig cfg;
  auto m = empty_maps(3);
  set(m, 0, 0, 4, 4, {0.5f, 0.5f, 0.5f, 0.5f, 0.95f}, {0.9f, 0.05f, 0.05f});  // class 0, score .855
  set(m, 0, 0, 4, 5, {0.1f, 0.5f, 0.5f, 0.5f, 0.9f}, {0.9f, 0.05f, 0.05f});   // IoU 0.72 with it, class 0: suppressed
  set(m, 0, 1, 4, 4, {0.5f, 0.5f, 0.5f, 0.5f, 0.9f}, {0.05f, 0.05f, 0.9f});   // same place, class 2: kept
  set(m, 2, 2, 0, 0, {0.5f, 0.5f, 0.5f, 0.5f, 0.2f}, {0.9f, 0.9f, 0.05f});    // score .18 < .25: dropped
  auto d = postprocess(m, cfg, NmsConfig{});
  REQUIRE(d[0].size() == 2);
  CHECK(d[0][0].cls == 0);
  CHECK(d[0][0].score == Approx(0.855f));
  CHECK(d[0][1].cls == 2);
  NmsConfig val;
  val.conf = 0.001f;
  val.iou = 0.6f;
  val.multi_label = true;
  auto v = postprocess(m, cfg, val);
  // Validation settings: one candidate per class above 0.001 for each of the 4 boxes (12), of which
  // the IoU-0.72 box B loses to box A in classes 0, 1 and 2 ... except in class 2, where box C (0.81)
  // ranks first and B still loses to A (0.0475 > 0.045): 3 kept per class.
  REQUIRE(v[0].size() == 9);
  int per_class[3] = {0, 0, 0};
  for (auto& e : v[0]) per_class[e.cls]++;
  CHECK(per_class[0] == 3);
  CHECK(per_class[1] == 3);
  CHECK(per_class[2] == 3);
  CHECK(v[0][0].score == Approx(0.855f));
  for (size_t i = 1; i < v[0].size(); ++i) CHECK(v[0][i].score <= v[0][i - 1].score);
  val.max_det = 1;
  CHECK(postprocess(m, cfg, val)[0].size() == 1);
}

TEST_CASE("nms keeps the best of overlapping boxes of one class", "[postprocess]") {
  std::vector<Detection> d = {{0, 0, 10, 10, 0.9f, 0, 0}, {1, 1, 11, 11, 0.8f, 0, 0}, {20, 20, 30, 30, 0.7f, 0, 0},
                              {1, 1, 11, 11, 0.6f, 1, 0}};
  CHECK(box_iou(d[0], d[1]) == Approx(81.f / 119.f));
  CHECK(nms(d, 0.45f, 300) == std::vector<int>{0, 2, 3});
  CHECK(nms(d, 0.7f, 300) == std::vector<int>{0, 1, 2, 3});
  CHECK(nms(d, 0.45f, 2) == std::vector<int>{0, 2});
}
