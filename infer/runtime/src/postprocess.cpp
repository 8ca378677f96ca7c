#include "aerolite/postprocess.h"

#include <algorithm>
#include <cmath>

#include "aerolite/graph.h"

namespace aerolite {

namespace {
inline float sigmoidf(float x) { return x >= 0 ? 1.f / (1.f + std::exp(-x)) : std::exp(x) / (1.f + std::exp(x)); }
}  // namespace

float box_iou(const Detection& a, const Detection& b) {
  const float iw = std::max(0.f, std::min(a.x2, b.x2) - std::max(a.x1, b.x1));
  const float ih = std::max(0.f, std::min(a.y2, b.y2) - std::max(a.y1, b.y1));
  const float inter = iw * ih;
  const float ua = (a.x2 - a.x1) * (a.y2 - a.y1) + (b.x2 - b.x1) * (b.y2 - b.y1) - inter;
  return ua > 0 ? inter / ua : 0.f;
}

std::vector<int> nms(const std::vector<Detection>& d, float iou_threshold, int max_keep) {
  std::vector<int> keep;
  std::vector<char> removed(d.size(), 0);
  for (size_t i = 0; i < d.size() && static_cast<int>(keep.size()) < max_keep; ++i) {
    if (removed[i]) continue;
    keep.push_back(static_cast<int>(i));
    for (size_t j = i + 1; j < d.size(); ++j)
      if (!removed[j] && d[j].cls == d[i].cls && box_iou(d[i], d[j]) > iou_threshold) removed[j] = 1;
  }
  return keep;
}

std::vector<std::vector<Detection>> postprocess(const std::vector<nn::Tensor>& det, const ModelConfig& cfg,
                                                const NmsConfig& nc_cfg) {
  NN_CHECK(det.size() == 3, "postprocess: expects the three detection maps");
  const int64_t B = det[0].size(0), nc = cfg.nc, no = 5 + nc;
  std::vector<std::vector<Detection>> out(B);
  std::vector<nn::Tensor> maps;
  for (auto& t : det) maps.push_back(t.to(nn::DType::F32).contiguous());
  for (int64_t b = 0; b < B; ++b) {
    std::vector<Detection> cand;
    for (int i = 0; i < 3; ++i) {
      const nn::Tensor& m = maps[i];
      NN_CHECK(m.dim() == 4 && m.size(1) == 3 * no, "postprocess: map " + std::to_string(i) + " is " + m.str());
      const int64_t ny = m.size(2), nx = m.size(3), hw = ny * nx;
      const float stride = static_cast<float>(kStrides[i]);
      const float* base = m.data<float>() + b * 3 * no * hw;
      for (int a = 0; a < 3; ++a) {
        const float aw = static_cast<float>(cfg.anchors[i][2 * a]), ah = static_cast<float>(cfg.anchors[i][2 * a + 1]);
        const float* pa = base + a * no * hw;
        for (int64_t y = 0; y < ny; ++y)
          for (int64_t x = 0; x < nx; ++x) {
            const int64_t o = y * nx + x;
            const float obj = sigmoidf(pa[4 * hw + o]);
            if (obj <= nc_cfg.conf) continue;  // YOLOv5: candidates need obj > conf first
            const float cx = (2.f * sigmoidf(pa[0 * hw + o]) - 0.5f + x) * stride;
            const float cy = (2.f * sigmoidf(pa[1 * hw + o]) - 0.5f + y) * stride;
            const float sw = 2.f * sigmoidf(pa[2 * hw + o]), sh = 2.f * sigmoidf(pa[3 * hw + o]);
            const float w = sw * sw * aw, h = sh * sh * ah;
            Detection d{cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2, 0.f, 0, static_cast<int>(b)};
            if (nc_cfg.multi_label && nc > 1) {
              for (int c = 0; c < nc; ++c) {
                const float s = sigmoidf(pa[(5 + c) * hw + o]) * obj;
                if (s > nc_cfg.conf) {
                  d.score = s;
                  d.cls = c;
                  cand.push_back(d);
                }
              }
            } else {
              int best = 0;
              float bs = -1;
              for (int c = 0; c < nc; ++c) {
                const float s = sigmoidf(pa[(5 + c) * hw + o]) * obj;
                if (s > bs) bs = s, best = c;
              }
              if (bs > nc_cfg.conf) {
                d.score = bs;
                d.cls = best;
                cand.push_back(d);
              }
            }
          }
      }
    }
    std::stable_sort(cand.begin(), cand.end(), [](const Detection& p, const Detection& q) { return p.score > q.score; });
    if (static_cast<int>(cand.size()) > nc_cfg.max_candidates) cand.resize(nc_cfg.max_candidates);
    for (int k : nms(cand, nc_cfg.iou, nc_cfg.max_det)) out[b].push_back(cand[k]);
  }
  return out;
}

}  // namespace aerolite
