#include "aerolite/train/metrics.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <numeric>

namespace aerolite {

double iou_threshold(int k) { return 0.5 + 0.05 * k; }

namespace {

// numpy.interp for increasing xp (duplicates allowed): the segment [xp[j], xp[j+1]) holding x.
double np_interp(double x, const std::vector<double>& xp, const std::vector<double>& fp, double left, double right) {
  const size_t n = xp.size();
  if (n == 0) return left;
  if (x < xp[0]) return left;
  if (x > xp[n - 1]) return right;
  if (x == xp[n - 1]) return fp[n - 1];
  const size_t j = static_cast<size_t>(std::upper_bound(xp.begin(), xp.end(), x) - xp.begin()) - 1;
  const double slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]);
  return slope * (x - xp[j]) + fp[j];
}

// YOLOv5's match pruning: highest IoU first, one label per detection, then one detection per label
// (first in detection order, as np.unique(return_index) leaves them).
struct Match {
  size_t label, det;
  double iou;
};
std::vector<Match> prune_matches(std::vector<Match> m, bool resort_before_labels) {
  if (m.size() <= 1) return m;
  // numpy: matches[matches[:, 2].argsort()[::-1]], i.e. ascending (stable for small arrays), reversed:
  // among equal IoUs the later pair comes first.
  auto by_iou_desc = [](std::vector<Match>& v) {
    std::stable_sort(v.begin(), v.end(), [](const Match& a, const Match& b) { return a.iou < b.iou; });
    std::reverse(v.begin(), v.end());
  };
  by_iou_desc(m);
  std::map<size_t, Match> by_det;  // ordered by detection index
  for (const Match& x : m) by_det.emplace(x.det, x);
  std::vector<Match> d;
  for (auto& [k, v] : by_det) d.push_back(v);
  if (resort_before_labels) by_iou_desc(d);
  std::map<size_t, Match> by_label;
  for (const Match& x : d) by_label.emplace(x.label, x);
  std::vector<Match> out;
  for (auto& [k, v] : by_label) out.push_back(v);
  return out;
}

}  // namespace

std::vector<std::array<bool, kIouThresholds>> match_predictions(const std::vector<int>& pred_cls,
                                                                const std::vector<int>& label_cls,
                                                                const std::function<double(size_t, size_t)>& iou) {
  std::vector<std::array<bool, kIouThresholds>> correct(pred_cls.size());
  for (auto& c : correct) c.fill(false);
  std::vector<std::vector<double>> m(label_cls.size(), std::vector<double>(pred_cls.size()));
  for (size_t l = 0; l < label_cls.size(); ++l)
    for (size_t d = 0; d < pred_cls.size(); ++d) m[l][d] = label_cls[l] == pred_cls[d] ? iou(d, l) : -1;
  for (int k = 0; k < kIouThresholds; ++k) {
    const double t = iou_threshold(k);
    std::vector<Match> cand;
    for (size_t l = 0; l < label_cls.size(); ++l)
      for (size_t d = 0; d < pred_cls.size(); ++d)
        if (m[l][d] >= t) cand.push_back({l, d, m[l][d]});
    for (const Match& x : prune_matches(cand, /*resort_before_labels=*/false)) correct[x.det][k] = true;
  }
  return correct;
}

double compute_ap(const std::vector<double>& recall, const std::vector<double>& precision) {
  std::vector<double> mrec{0.0}, mpre{1.0};
  mrec.insert(mrec.end(), recall.begin(), recall.end());
  mpre.insert(mpre.end(), precision.begin(), precision.end());
  mrec.push_back(1.0);
  mpre.push_back(0.0);
  for (size_t i = mpre.size() - 1; i-- > 0;) mpre[i] = std::max(mpre[i], mpre[i + 1]);  // precision envelope
  double ap = 0, prev = np_interp(0.0, mrec, mpre, mpre.front(), mpre.back());
  for (int i = 1; i <= 100; ++i) {  // trapezoid over 101 points
    const double x = i / 100.0, y = np_interp(x, mrec, mpre, mpre.front(), mpre.back());
    ap += (y + prev) / 2 * 0.01;
    prev = y;
  }
  return ap;
}

ApResult ap_per_class(const std::vector<std::array<bool, kIouThresholds>>& tp_in, const std::vector<double>& conf_in,
                      const std::vector<int>& cls_in, const std::vector<int>& target_cls, int nc) {
  const double eps = 1e-16;
  std::vector<size_t> order(conf_in.size());
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) { return conf_in[a] > conf_in[b]; });
  std::map<int, int> nt;
  for (int c : target_cls) nt[c]++;
  ApResult R;
  const int npx = 1000;
  std::vector<double> px(npx);
  for (int i = 0; i < npx; ++i) px[i] = static_cast<double>(i) / (npx - 1);
  std::vector<std::vector<double>> pc, rc;
  for (auto& [c, n_l] : nt) {
    R.classes.push_back(c);
    R.labels.push_back(n_l);
    std::array<double, kIouThresholds> ap{};
    std::vector<double> pcurve(npx, 0.0), rcurve(npx, 0.0), prc(npx, 0.0);
    std::vector<size_t> idx;
    for (size_t i : order)
      if (cls_in[i] == c) idx.push_back(i);
    if (!idx.empty() && n_l > 0) {
      const size_t n = idx.size();
      std::vector<double> negconf(n);
      std::vector<std::vector<double>> recall(kIouThresholds, std::vector<double>(n)),
          precision(kIouThresholds, std::vector<double>(n));
      for (int k = 0; k < kIouThresholds; ++k) {
        double tpc = 0, fpc = 0;
        for (size_t j = 0; j < n; ++j) {
          tpc += tp_in[idx[j]][k];
          fpc += 1 - tp_in[idx[j]][k];
          recall[k][j] = tpc / (n_l + eps);
          precision[k][j] = tpc / (tpc + fpc);
        }
      }
      for (size_t j = 0; j < n; ++j) negconf[j] = -conf_in[idx[j]];
      for (int i = 0; i < npx; ++i) {
        rcurve[i] = np_interp(-px[i], negconf, recall[0], 0.0, recall[0].back());
        pcurve[i] = np_interp(-px[i], negconf, precision[0], 1.0, precision[0].back());
      }
      for (int k = 0; k < kIouThresholds; ++k) ap[k] = compute_ap(recall[k], precision[k]);
      // PR curve at IoU 0.5 on the recall grid, from the precision envelope.
      std::vector<double> mrec{0.0}, mpre{1.0};
      mrec.insert(mrec.end(), recall[0].begin(), recall[0].end());
      mpre.insert(mpre.end(), precision[0].begin(), precision[0].end());
      mrec.push_back(1.0);
      mpre.push_back(0.0);
      for (size_t i = mpre.size() - 1; i-- > 0;) mpre[i] = std::max(mpre[i], mpre[i + 1]);
      for (int i = 0; i < npx; ++i) prc[i] = np_interp(px[i], mrec, mpre, mpre.front(), mpre.back());
    }
    R.ap.push_back(ap);
    pc.push_back(pcurve);
    rc.push_back(rcurve);
    R.pr_curve.push_back(prc);
  }
  const size_t ncls = R.classes.size();
  if (ncls == 0) return R;
  // F1 over confidence, mean over classes, smoothed with a box filter of 101 points (YOLOv5 smooth(f=0.1)).
  std::vector<double> f1m(npx, 0.0);
  for (size_t c = 0; c < ncls; ++c)
    for (int i = 0; i < npx; ++i) f1m[i] += 2 * pc[c][i] * rc[c][i] / (pc[c][i] + rc[c][i] + eps) / ncls;
  const int nf = 101, half = nf / 2;
  std::vector<double> padded;
  for (int i = 0; i < half; ++i) padded.push_back(f1m.front());
  padded.insert(padded.end(), f1m.begin(), f1m.end());
  for (int i = 0; i < half; ++i) padded.push_back(f1m.back());
  int best = 0;
  double best_v = -1;
  for (int i = 0; i < npx; ++i) {
    double s = 0;
    for (int k = 0; k < nf; ++k) s += padded[i + k];
    s /= nf;
    if (s > best_v) best_v = s, best = i;  // argmax: first maximum
  }
  for (size_t c = 0; c < ncls; ++c) {
    const double p = pc[c][best], r = rc[c][best];
    R.p.push_back(p);
    R.r.push_back(r);
    R.f1.push_back(2 * p * r / (p + r + eps));
    R.mp += p / ncls;
    R.mr += r / ncls;
    R.mf1 += R.f1.back() / ncls;
    R.map50 += R.ap[c][0] / ncls;
    for (int k = 0; k < kIouThresholds; ++k) R.map += R.ap[c][k] / (ncls * kIouThresholds);
  }
  (void)nc;
  return R;
}

void IouAccumulator::add(const float* prob, const float* target, int64_t hw) {
  for (size_t c = 0; c < inter_.size(); ++c)
    for (int64_t i = 0; i < hw; ++i) {
      const bool p = prob[c * hw + i] > 0.5f, t = target[c * hw + i] > 0.5f;
      inter_[c] += p && t;
      uni_[c] += p || t;
    }
}

std::vector<double> IouAccumulator::iou() const {
  std::vector<double> r(inter_.size());
  for (size_t c = 0; c < r.size(); ++c) r[c] = uni_[c] > 0 ? inter_[c] / uni_[c] : 1.0;
  return r;
}

double IouAccumulator::miou() const {
  auto v = iou();
  double s = 0;
  for (double x : v) s += x;
  return v.empty() ? 0 : s / v.size();
}

double box_iou(const LabelBox& l, const PredBox& p) {
  const double iw = std::max(0.f, std::min(l.x2, p.x2) - std::max(l.x1, p.x1));
  const double ih = std::max(0.f, std::min(l.y2, p.y2) - std::max(l.y1, p.y1));
  const double inter = iw * ih;
  const double u = double(l.x2 - l.x1) * (l.y2 - l.y1) + double(p.x2 - p.x1) * (p.y2 - p.y1) - inter;
  return u > 0 ? inter / u : 0;
}

ConfusionMatrix::ConfusionMatrix(int nc, double conf, double iou)
    : nc_(nc), conf_(conf), iou_(iou), m_(nc + 1, std::vector<double>(nc + 1, 0.0)) {}

void ConfusionMatrix::add(const std::vector<PredBox>& preds_in, const std::vector<LabelBox>& labels) {
  std::vector<PredBox> preds;
  for (const auto& p : preds_in)
    if (p.score > conf_) preds.push_back(p);
  std::vector<Match> cand;
  for (size_t l = 0; l < labels.size(); ++l)
    for (size_t d = 0; d < preds.size(); ++d) {
      const double v = box_iou(labels[l], preds[d]);
      if (v > iou_) cand.push_back({l, d, v});
    }
  const std::vector<Match> m = prune_matches(cand, /*resort_before_labels=*/true);
  for (size_t l = 0; l < labels.size(); ++l) {
    int hits = 0;
    size_t det = 0;
    for (const Match& x : m)
      if (x.label == l) ++hits, det = x.det;
    if (hits == 1) m_[preds[det].cls][labels[l].cls] += 1;
    else m_[nc_][labels[l].cls] += 1;  // missed: background
  }
  if (!m.empty())
    for (size_t d = 0; d < preds.size(); ++d) {
      bool matched = false;
      for (const Match& x : m) matched = matched || x.det == d;
      if (!matched) m_[preds[d].cls][nc_] += 1;  // false positive: background
    }
}

}  // namespace aerolite
