// A small synthetic COCO dataset drawn with OpenCV for training tests: big, clear shapes so a tiny
// model can overfit it in seconds. Nest: a white 1:2 box; QR code: a dark square with white
// modules on the left part of the nest; houses: grey quadrilaterals. Written as the aerolite-synth layout
// (annotations/instances_{train,val}.json, images/{train,val}/), with train == val.
#pragma once

#include <nlohmann/json.hpp>

#include <filesystem>
#include <fstream>
#include <random>
#include <string>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

inline void make_toy_dataset(const std::filesystem::path& root, int n, int size, uint64_t seed) {
  namespace fs = std::filesystem;
  std::mt19937_64 rng(seed);
  auto U = [&](double a, double b) { return std::uniform_real_distribution<double>(a, b)(rng); };
  nlohmann::json coco = {{"images", nlohmann::json::array()}, {"annotations", nlohmann::json::array()},
                         {"categories", {{{"id", 1}, {"name", "Nest"}}, {{"id", 2}, {"name", "QRcode"}}, {{"id", 3}, {"name", "House"}}}}};
  int ann = 1;
  for (const char* split : {"train", "val"}) fs::create_directories(root / "images" / split);
  fs::create_directories(root / "annotations");
  auto poly_json = [](const std::vector<cv::Point2f>& p) {
    nlohmann::json s = nlohmann::json::array();
    for (auto& q : p) s.push_back(q.x), s.push_back(q.y);
    return nlohmann::json::array({s});
  };
  auto add = [&](int image_id, int cat, const std::vector<cv::Point2f>& p) {
    cv::Rect2f r = cv::boundingRect(p);
    coco["annotations"].push_back({{"id", ann++}, {"image_id", image_id}, {"category_id", cat},
                                   {"segmentation", poly_json(p)}, {"bbox", {r.x, r.y, r.width, r.height}},
                                   {"area", cv::contourArea(p)}, {"iscrowd", 0}});
  };
  for (int i = 0; i < n; ++i) {
    cv::Mat img(size, size, CV_8UC3, cv::Scalar(60 + U(0, 40), 110 + U(0, 40), 60 + U(0, 30)));
    const int id = i + 1;
    // One house in a corner half of the time.
    if (i % 2 == 0) {
      const float x = static_cast<float>(U(0.05, 0.2) * size), y = static_cast<float>(U(0.05, 0.2) * size);
      const float w = static_cast<float>(U(0.25, 0.35) * size), h = static_cast<float>(U(0.2, 0.3) * size);
      std::vector<cv::Point2f> hp = {{x, y}, {x + w, y}, {x + w, y + h}, {x, y + h}};
      std::vector<cv::Point> ip(hp.begin(), hp.end());
      cv::fillConvexPoly(img, ip, cv::Scalar(150, 150, 160), cv::LINE_8);
      add(id, 3, hp);
    }
    // The nest, 1:2, somewhere in the lower right, with a QR code on its left part (off the nest's
    // center, so the two objects do not share the anchor cells of a 128-pixel image).
    const float nw = static_cast<float>(U(0.3, 0.4) * size), nh = nw / 2;
    const float nx = static_cast<float>(U(0.45, 0.95) * size - nw), ny = static_cast<float>(U(0.5, 0.95) * size - nh);
    std::vector<cv::Point2f> np = {{nx, ny}, {nx + nw, ny}, {nx + nw, ny + nh}, {nx, ny + nh}};
    std::vector<cv::Point> inp(np.begin(), np.end());
    cv::fillConvexPoly(img, inp, cv::Scalar(245, 245, 245), cv::LINE_8);
    add(id, 1, np);
    const float q = nh * 0.7f, qx = nx + nw * 0.08f, qy = ny + (nh - q) / 2;
    std::vector<cv::Point2f> qp = {{qx, qy}, {qx + q, qy}, {qx + q, qy + q}, {qx, qy + q}};
    std::vector<cv::Point> iqp(qp.begin(), qp.end());
    cv::fillConvexPoly(img, iqp, cv::Scalar(20, 20, 20), cv::LINE_8);
    for (int k = 0; k < 6; ++k) {
      const int mx = static_cast<int>(qx + U(0.1, 0.8) * q), my = static_cast<int>(qy + U(0.1, 0.8) * q);
      cv::rectangle(img, cv::Rect(mx, my, std::max(1, static_cast<int>(q / 6)), std::max(1, static_cast<int>(q / 6))),
                    cv::Scalar(230, 230, 230), cv::FILLED);
    }
    add(id, 2, qp);
    char name[32];
    std::snprintf(name, sizeof name, "%06d.png", id);
    for (const char* split : {"train", "val"}) cv::imwrite((root / "images" / split / name).string(), img);
    coco["images"].push_back({{"id", id}, {"file_name", name}, {"width", size}, {"height", size}});
  }
  for (const char* split : {"train", "val"}) {
    std::ofstream o(root / "annotations" / (std::string("instances_") + split + ".json"));
    o << coco.dump();
  }
}
