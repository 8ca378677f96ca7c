#include "aerolite/train/loss.h"

#include <cmath>

#include "aerolite/graph.h"
#include "nn/dispatch.h"

namespace aerolite {

using nn::Tensor;
using nn::Var;

std::array<LevelMatch, 3> build_targets(const Tensor& targets_in, const ModelConfig& cfg,
                                        const std::array<std::array<int64_t, 2>, 3>& grid, double anchor_t) {
  NN_CHECK(targets_in.dim() == 2 && (targets_in.size(1) == 6 || targets_in.numel() == 0),
           "build_targets: targets must be (M,6) as image, class, cx, cy, w, h; got " + targets_in.str());
  const std::vector<double> t = targets_in.to_vector();
  const int64_t nt = targets_in.numel() ? targets_in.size(0) : 0;
  const double g = 0.5;
  const int off[5][2] = {{0, 0}, {1, 0}, {0, 1}, {-1, 0}, {0, -1}};
  std::array<LevelMatch, 3> out;
  for (int i = 0; i < 3; ++i) {
    const double stride = static_cast<double>(kStrides[i]);
    const int64_t ny = grid[i][0], nx = grid[i][1];
    LevelMatch& m = out[i];
    // YOLOv5 order: the selected (anchor, target) pairs in anchor-major order for each of the five
    // offsets in turn (t.repeat((5,1,1))[j]).
    struct Cand {
      int64_t a, k;
      double gx, gy, gw, gh;
    };
    std::vector<Cand> keep;
    for (int a = 0; a < 3; ++a) {
      const double aw = cfg.anchors[i][2 * a] / stride, ah = cfg.anchors[i][2 * a + 1] / stride;
      for (int64_t k = 0; k < nt; ++k) {
        const double gw = t[k * 6 + 4] * nx, gh = t[k * 6 + 5] * ny;
        const double rw = gw / aw, rh = gh / ah;
        const double r = std::max(std::max(rw, 1 / rw), std::max(rh, 1 / rh));
        if (r < anchor_t) keep.push_back({a, k, t[k * 6 + 2] * nx, t[k * 6 + 3] * ny, gw, gh});
      }
    }
    for (int o = 0; o < 5; ++o)
      for (const Cand& c : keep) {
        const double gxi = nx - c.gx, gyi = ny - c.gy;
        bool sel = true;
        if (o == 1) sel = std::fmod(c.gx, 1.0) < g && c.gx > 1;
        if (o == 2) sel = std::fmod(c.gy, 1.0) < g && c.gy > 1;
        if (o == 3) sel = std::fmod(gxi, 1.0) < g && gxi > 1;
        if (o == 4) sel = std::fmod(gyi, 1.0) < g && gyi > 1;
        if (!sel) continue;
        const double ox = off[o][0] * g, oy = off[o][1] * g;
        // (gxy - offsets).long(): truncation toward zero, as torch's .long()
        const int64_t gi_raw = static_cast<int64_t>(c.gx - ox), gj_raw = static_cast<int64_t>(c.gy - oy);
        m.b.push_back(static_cast<int64_t>(t[c.k * 6 + 0]));
        m.a.push_back(c.a);
        const int64_t gj = std::min<int64_t>(std::max<int64_t>(gj_raw, 0), ny - 1);
        const int64_t gi = std::min<int64_t>(std::max<int64_t>(gi_raw, 0), nx - 1);
        m.gj.push_back(gj);
        m.gi.push_back(gi);
        // YOLOv5 clamps gj/gi in place (they are views of gij), so tbox uses the clamped cell.
        m.tbox.push_back({c.gx - gi, c.gy - gj, c.gw, c.gh});
        m.tcls.push_back(static_cast<int64_t>(t[c.k * 6 + 1]));
        m.anchor.push_back({cfg.anchors[i][2 * c.a] / stride, cfg.anchors[i][2 * c.a + 1] / stride});
      }
  }
  return out;
}

DetectionLoss detection_loss(nn::Context& ctx, const std::vector<Var>& p, const Tensor& targets,
                             const ModelConfig& cfg, int imgsz, const LossConfig& lc) {
  NN_CHECK(p.size() == 3, "detection_loss: expects the three detection maps");
  const int64_t B = p[0].size(0), nc = cfg.nc, no = 5 + nc, na = 3;
  const double nl = 3;
  const double gbox = lc.box * 3 / nl, gcls = lc.cls * nc / 80.0 * 3 / nl,
               gobj = lc.obj * std::pow(imgsz / 640.0, 2) * 3 / nl;
  std::array<std::array<int64_t, 2>, 3> grid;
  for (int i = 0; i < 3; ++i) {
    NN_CHECK(p[i].dim() == 4 && p[i].size(1) == na * no,
             "detection_loss: map " + std::to_string(i) + " is " + p[i].value().str() + ", expected (B," +
                 std::to_string(na * no) + ",ny,nx)");
    grid[i] = {p[i].size(2), p[i].size(3)};
  }
  DetectionLoss L;
  L.matches = build_targets(targets, cfg, grid, lc.anchor_t);
  const nn::DType dt = p[0].dtype();
  Var lbox, lobj, lcls;
  auto add_to = [&](Var& acc, const Var& v) { acc = acc.defined() ? nn::add(ctx, acc, v) : v; };
  for (int i = 0; i < 3; ++i) {
    const LevelMatch& m = L.matches[i];
    const int64_t ny = grid[i][0], nx = grid[i][1];
    // (B, na*no, ny, nx) -> (B, na, ny, nx, no) -> rows of `no` values
    Var pi = nn::permute(ctx, nn::reshape(ctx, p[i], {B, na, no, ny, nx}), {0, 1, 3, 4, 2});
    Var rows = nn::reshape(ctx, pi, {B * na * ny * nx, no});
    Tensor tobj = Tensor::zeros({B * na * ny * nx, 1}, dt);
    const int64_t n = static_cast<int64_t>(m.b.size());
    if (n) {
      std::vector<int64_t> idx(n);
      for (int64_t k = 0; k < n; ++k) idx[k] = ((m.b[k] * na + m.a[k]) * ny + m.gj[k]) * nx + m.gi[k];
      Var ps = nn::index_select(ctx, rows, idx);  // (n, no)
      Var pxy = nn::affine(ctx, nn::sigmoid(ctx, nn::slice(ctx, ps, 1, 0, 2)), 2.0, -0.5);
      Var s2 = nn::affine(ctx, nn::sigmoid(ctx, nn::slice(ctx, ps, 1, 2, 4)), 2.0, 0.0);
      std::vector<double> anc(2 * n), tb(4 * n);
      for (int64_t k = 0; k < n; ++k) {
        anc[2 * k] = m.anchor[k][0], anc[2 * k + 1] = m.anchor[k][1];
        for (int j = 0; j < 4; ++j) tb[4 * k + j] = m.tbox[k][j];
      }
      Var pwh = nn::mul(ctx, nn::mul(ctx, s2, s2), Var(Tensor::from_data({n, 2}, anc).to(dt)));
      Var pbox = nn::concat(ctx, {pxy, pwh}, 1);
      Var iou = nn::ciou(ctx, pbox, Var(Tensor::from_data({n, 4}, tb).to(dt)), /*detach_alpha=*/true);
      add_to(lbox, nn::affine(ctx, nn::mean(ctx, iou), -1.0, 1.0));
      // Objectness target: the detached CIoU clamped at 0; for repeated cells the last write wins.
      const std::vector<double> iv = iou.value().to_vector();
      nn::dispatch(dt, [&](auto tag) {
        using T = NN_TYPE(tag);
        T* po = tobj.data<T>();
        for (int64_t k = 0; k < n; ++k) po[idx[k]] = static_cast<T>(std::max(iv[k], 0.0));
      });
      if (nc > 1) {
        Tensor tc = Tensor::zeros({n, nc}, dt);
        for (int64_t k = 0; k < n; ++k) {
          NN_CHECK(m.tcls[k] >= 0 && m.tcls[k] < nc,
                   "detection_loss: target class " + std::to_string(m.tcls[k]) + " out of range for nc " + std::to_string(nc));
          nn::dispatch(dt, [&](auto tag) { tc.data<NN_TYPE(tag)>()[k * nc + m.tcls[k]] = 1; });
        }
        add_to(lcls, nn::focal_bce(ctx, nn::slice(ctx, ps, 1, 5, no), tc, lc.fl_gamma, lc.fl_alpha));
      }
    }
    Var obj = nn::focal_bce(ctx, nn::slice(ctx, rows, 1, 4, 5), tobj, lc.fl_gamma, lc.fl_alpha);
    add_to(lobj, nn::affine(ctx, obj, lc.balance[i], 0.0));
  }
  Var total = nn::affine(ctx, lobj, gobj, 0.0);
  L.obj = total.item();
  if (lbox.defined()) {
    Var b = nn::affine(ctx, lbox, gbox, 0.0);
    L.box = b.item();
    total = nn::add(ctx, total, b);
  }
  if (lcls.defined()) {
    Var c = nn::affine(ctx, lcls, gcls, 0.0);
    L.cls = c.item();
    total = nn::add(ctx, total, c);
  }
  L.total = nn::affine(ctx, total, static_cast<double>(B), 0.0);
  return L;
}

SegmentationLoss segmentation_loss(nn::Context& ctx, const Var& logits, const Tensor& masks_in, const LossConfig& lc) {
  NN_CHECK(logits.dim() == 4 && masks_in.shape() == logits.shape(),
           "segmentation_loss: logits " + logits.value().str() + " and masks " + masks_in.str() + " must match");
  const nn::DType dt = logits.dtype();
  const Tensor masks = masks_in.to(dt).contiguous();
  const int64_t B = masks.size(0), C = masks.size(1), HW = masks.size(2) * masks.size(3);
  // Paper eq. 14: positives weighted N/(2 N_pos), negatives N/(2 N_neg), counts per class over the batch.
  const std::vector<double> mv = masks.to_vector();
  std::vector<double> npos(C, 0);
  for (int64_t b = 0; b < B; ++b)
    for (int64_t c = 0; c < C; ++c)
      for (int64_t i = 0; i < HW; ++i) npos[c] += mv[(b * C + c) * HW + i] > 0.5;
  const double N = static_cast<double>(B * HW);
  std::vector<double> w(mv.size());
  for (int64_t b = 0; b < B; ++b)
    for (int64_t c = 0; c < C; ++c) {
      const double nneg = N - npos[c];
      const double wp = npos[c] > 0 ? N / (2 * npos[c]) : 0, wn = nneg > 0 ? N / (2 * nneg) : 0;
      for (int64_t i = 0; i < HW; ++i) {
        const int64_t o = (b * C + c) * HW + i;
        w[o] = mv[o] > 0.5 ? wp : wn;
      }
    }
  const Tensor weight = Tensor::from_data(masks.shape(), w).to(dt);
  SegmentationLoss L;
  Var dice = nn::dice_loss(ctx, logits, masks);
  Var wbce = nn::bce_with_logits(ctx, logits, masks, weight, Tensor(), nn::Reduction::Mean);
  Var focal = nn::focal_bce(ctx, logits, masks, lc.seg_gamma, lc.seg_alpha, nn::Reduction::Mean);
  L.dice = dice.item(), L.wbce = wbce.item(), L.focal = focal.item();
  L.total = nn::add(ctx, nn::add(ctx, nn::affine(ctx, dice, lc.seg_dice, 0.0), nn::affine(ctx, wbce, lc.seg_wbce, 0.0)),
                    nn::affine(ctx, focal, lc.seg_focal, 0.0));
  return L;
}

TotalLoss total_loss(nn::Context& ctx, const std::vector<Var>& outputs, const Tensor& targets, const Tensor& masks,
                     const ModelConfig& cfg, int imgsz, const LossConfig& lc) {
  TotalLoss T;
  T.det = detection_loss(ctx, {outputs[0], outputs[1], outputs[2]}, targets, cfg, imgsz, lc);
  T.total = T.det.total;
  if (cfg.seg && outputs.size() > 3 && masks.defined()) {
    T.seg = segmentation_loss(ctx, outputs[3], masks, lc);
    const double batch = static_cast<double>(outputs[3].size(0));
    T.total = nn::add(ctx, T.total, nn::affine(ctx, T.seg.total, lc.lambda_seg * batch, 0.0));
  }
  return T;
}

}  // namespace aerolite
