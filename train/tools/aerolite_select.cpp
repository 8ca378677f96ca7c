// aerolite-select: active data labelling (paper Algorithm 2). Picks the k unlabeled images that are
// most different from what is labeled already: greedily, the pool image with the largest mean L2
// distance to the labeled set (which then joins the labeled set), in pixel space or in the model's
// feature space (global average of the backbone's SPPF output).
//   aerolite-select --labeled A --pool B -k N [--space pixels|features --weights W --imgsz N] [--out LIST]
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <opencv2/imgproc.hpp>

#include "aerolite/cli.h"
#include "aerolite/data/coco.h"
#include "aerolite/infer_model.h"
#include "nn/atomic_file.h"
#include "nn/omp_wait.h"
#include "nn/safetensors.h"

using namespace aerolite;
namespace fs = std::filesystem;

namespace {
std::vector<std::string> list_images(const std::string& dir) {
  std::vector<std::string> v;
  if (!fs::is_directory(dir)) throw nn::Error(dir + ": not a folder");
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    std::string ext = e.path().extension().string();
    for (auto& ch : ext) ch = static_cast<char>(std::tolower(ch));
    if (e.is_regular_file() && (ext == ".jpg" || ext == ".jpeg" || ext == ".png")) v.push_back(e.path().string());
  }
  std::sort(v.begin(), v.end());
  return v;
}

cv::Mat center_square(const cv::Mat& rgb) {
  const int s = std::min(rgb.cols, rgb.rows);
  return rgb(cv::Rect((rgb.cols - s) / 2, (rgb.rows - s) / 2, s, s));
}

class Describer {
 public:
  Describer(const std::string& space, const std::string& weights, int imgsz) : space_(space), imgsz_(imgsz) {
    if (space_ == "features") {
      if (weights.empty()) throw nn::Error("--space features needs --weights");
      nn::TensorFile wf = nn::load_safetensors(weights);
      if (!wf.metadata.count("config")) throw nn::Error(weights + ": no model config in the metadata");
      Graph g = build_graph(ModelConfig::from_json_text(wf.metadata.at("config"), weights));
      for (size_t i = 0; i < g.nodes.size(); ++i)
        if (g.nodes[i].module == "backbone.sppf") node_ = static_cast<int>(i);
      model_ = std::make_unique<InferModel>(g, load_weights(g, weights));
    } else if (space_ != "pixels") {
      throw nn::Error("--space must be pixels or features, got " + space_);
    }
  }
  std::vector<float> operator()(const std::string& path) {
    cv::Mat rgb = data::decode_image_rgb(path);
    const int side = space_ == "pixels" ? 32 : imgsz_;
    cv::Mat small;
    cv::resize(center_square(rgb), small, cv::Size(side, side), 0, 0, cv::INTER_AREA);
    if (space_ == "pixels") {
      std::vector<float> v;
      small.reshape(1, 1).convertTo(small, CV_32F, 1.0 / 255);
      v.assign(small.ptr<float>(), small.ptr<float>() + small.total());
      return v;
    }
    nn::Tensor x = nn::Tensor::empty({1, 3, side, side});
    for (int y = 0; y < side; ++y)
      for (int xx = 0; xx < side; ++xx)
        for (int c = 0; c < 3; ++c) x.data<float>()[(c * side + y) * side + xx] = small.at<cv::Vec3b>(y, xx)[c] / 255.f;
    nn::Tensor f = model_->run_nodes(ctx_, x, {node_})[0];  // (1, C, h, w)
    const int64_t C = f.size(1), hw = f.size(2) * f.size(3);
    std::vector<float> v(C, 0.f);
    for (int64_t c = 0; c < C; ++c)
      for (int64_t i = 0; i < hw; ++i) v[c] += f.data<float>()[c * hw + i] / hw;
    return v;
  }

 private:
  std::string space_;
  int imgsz_;
  int node_ = -1;
  std::unique_ptr<InferModel> model_;
  nn::Context ctx_{2};
};

double l2(const std::vector<float>& a, const std::vector<float>& b) {
  double s = 0;
  for (size_t i = 0; i < a.size(); ++i) s += (a[i] - b[i]) * static_cast<double>(a[i] - b[i]);
  return std::sqrt(s);
}
}  // namespace

int main(int argc, char** argv) {
  nn::use_passive_openmp_wait(argv);  // see nn/omp_wait.h
  std::string labeled, labeled_images, pool, space = "pixels", weights, out;
  int k = 0, imgsz = 320;
  CLI::App app{"Active data labelling (paper Algorithm 2): picks the k unlabeled images most different from the\n"
               "labeled ones, greedily, in pixel or model feature space; prints each pick and its mean distance.\n"
               "  aerolite-select --labeled A --pool B -k N [options]",
               "aerolite-select"};
  cli::setup(app);
  app.add_option("--labeled", labeled, "Labeled images: a folder, or a COCO annotation file (images from --labeled-images)")
      ->type_name("A")
      ->required();
  app.add_option("--labeled-images", labeled_images, "The image folder of a COCO --labeled")->type_name("DIR");
  app.add_option("--pool", pool, "Unlabeled images: a folder")->type_name("B")->required();
  app.add_option("-k,--k", k, "How many to pick")->type_name("N")->required()->check(CLI::PositiveNumber);
  app.add_option("--space", space, "pixels (32x32 RGB of the center crop) or features (needs --weights)")
      ->type_name("S")
      ->check(CLI::IsMember({"pixels", "features"}));
  app.add_option("--weights", weights, "Model weights for --space features")->type_name("W");
  app.add_option("--imgsz", imgsz, "Model input for --space features")->type_name("N");
  app.add_option("--out", out, "Also write the picked paths, one per line (default: stdout only)")->type_name("LIST");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  try {
    std::vector<std::string> lab;
    if (fs::is_directory(labeled)) {
      lab = list_images(labeled);
    } else {
      if (labeled_images.empty()) throw nn::Error("--labeled " + labeled + " is a COCO file: pass --labeled-images DIR");
      data::CocoOptions co;
      co.unknown_categories_fatal = false;
      for (const auto& im : data::load_coco(labeled, labeled_images, co).images) lab.push_back(im.path);
    }
    const std::vector<std::string> cand = list_images(pool);
    if (cand.empty()) throw nn::Error(pool + ": no images");
    Describer describe(space, weights, imgsz);
    std::vector<std::vector<float>> lf, pf;
    for (size_t i = 0; i < lab.size(); ++i) {
      lf.push_back(describe(lab[i]));
      std::fprintf(stderr, "\rdescribing labeled %zu/%zu", i + 1, lab.size());
    }
    std::fprintf(stderr, "\n");
    for (size_t i = 0; i < cand.size(); ++i) {
      pf.push_back(describe(cand[i]));
      std::fprintf(stderr, "\rdescribing pool %zu/%zu", i + 1, cand.size());
    }
    std::fprintf(stderr, "\n");
    // mean distance of each pool image to the labeled set, updated as picks join it
    std::vector<double> sum(cand.size(), 0.0);
    size_t n = lf.size();
    for (size_t j = 0; j < cand.size(); ++j)
      for (const auto& f : lf) sum[j] += l2(pf[j], f);
    std::vector<bool> taken(cand.size(), false);
    std::vector<std::string> picked;
    for (int r = 0; r < k && picked.size() < cand.size(); ++r) {
      size_t best = cand.size();
      double bv = -1;
      for (size_t j = 0; j < cand.size(); ++j) {
        if (taken[j]) continue;
        // With nothing labeled yet, start from the image farthest from the pool's mean.
        const double v = n ? sum[j] / n : l2(pf[j], std::vector<float>(pf[j].size(), 0.f));
        if (v > bv) bv = v, best = j;
      }
      taken[best] = true;
      picked.push_back(cand[best]);
      std::printf("%s\t%.6f\n", cand[best].c_str(), bv);
      for (size_t j = 0; j < cand.size(); ++j) sum[j] += l2(pf[j], pf[best]);
      ++n;
    }
    if (!out.empty()) {
      std::string list;
      for (auto& p : picked) list += p + "\n";
      nn::write_file_atomic(out, list, "aerolite-select");
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "aerolite-select: %s\n", e.what());
    return 1;
  }
  return 0;
}
