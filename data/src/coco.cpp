// COCO instance annotation reader (see coco.h for the error policy).
#include "aerolite/data/coco.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <sstream>
#include <unordered_map>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace aerolite::data {

namespace fs = std::filesystem;
using nlohmann::json;

const std::vector<std::string>& default_class_names() {
  static const std::vector<std::string> names = {"nest", "qrcode", "house"};
  return names;
}

size_t CocoDataset::num_instances() const {
  size_t n = 0;
  for (auto& im : images) n += im.instances.size();
  return n;
}

namespace {

std::string normalise(const std::string& s) {
  std::string out;
  for (unsigned char c : s)
    if (std::isalnum(c)) out.push_back(static_cast<char>(std::tolower(c)));
  return out;
}

std::vector<std::string> split_aliases(const std::string& entry) {
  std::vector<std::string> out;
  std::string cur;
  for (char c : entry) {
    if (c == '|') {
      out.push_back(cur);
      cur.clear();
    } else {
      cur.push_back(c);
    }
  }
  out.push_back(cur);
  return out;
}

std::string fmt_num(double v) {
  std::ostringstream o;
  o << v;
  return o.str();
}

std::string json_type(const json& j) { return j.type_name(); }

// Integral JSON number (3 or 3.0) -> int64; nullopt otherwise.
std::optional<int64_t> as_int(const json& j) {
  if (j.is_number_integer()) return j.get<int64_t>();
  if (j.is_number_float()) {
    const double d = j.get<double>();
    if (std::isfinite(d) && std::floor(d) == d && std::fabs(d) < 9e15) return static_cast<int64_t>(d);
  }
  return std::nullopt;
}

std::string ids_list(const std::vector<int64_t>& ids) {
  std::string s;
  const size_t shown = std::min<size_t>(ids.size(), 8);
  for (size_t i = 0; i < shown; ++i) s += (i ? ", " : "") + std::to_string(ids[i]);
  if (ids.size() > shown) s += ", ...";
  return s;
}

struct Reader {
  const std::string& src;
  const std::string image_dir;
  const CocoOptions& opt;
  CocoDataset& ds;

  [[noreturn]] void fail(const std::string& msg) const { throw DataError(src + ": " + msg); }
  void warn(const std::string& msg) const { ds.warnings.push_back(src + ": " + msg); }

  static std::string ann_where(int64_t ann_id, bool has_id, size_t idx) {
    if (has_id) return "annotation id " + std::to_string(ann_id) + " (annotations[" + std::to_string(idx) + "])";
    return "annotation at annotations[" + std::to_string(idx) + "] (no id)";
  }

  std::string resolve(const std::string& file_name, bool* found) const {
    std::string fn = file_name;
    std::replace(fn.begin(), fn.end(), '\\', '/');
    fs::path p(fn);
    *found = true;
    if (p.is_absolute()) {
      if (opt.check_images) *found = fs::exists(p);
      return p.string();
    }
    fs::path first = fs::path(image_dir) / p;
    if (!opt.check_images) return first.lexically_normal().string();
    std::error_code ec;
    if (fs::is_regular_file(first, ec)) return first.lexically_normal().string();
    fs::path second = fs::path(image_dir) / p.filename();
    if (fs::is_regular_file(second, ec)) return second.lexically_normal().string();
    *found = false;
    return first.lexically_normal().string();
  }
};

}  // namespace

int match_class(const std::vector<std::string>& class_names, const std::string& name) {
  const std::string n = normalise(name);
  if (n.empty()) return -1;
  for (size_t i = 0; i < class_names.size(); ++i)
    for (const auto& a : split_aliases(class_names[i]))
      if (normalise(a) == n) return static_cast<int>(i);
  return -1;
}

std::string class_display_name(const std::string& entry) { return split_aliases(entry).front(); }

CocoDataset load_coco(const std::string& annotations_json, const std::string& image_dir, const CocoOptions& opt) {
  std::ifstream f(annotations_json, std::ios::binary);
  if (!f) throw DataError(annotations_json + ": cannot open the annotation file (no such file or not readable)");
  std::stringstream ss;
  ss << f.rdbuf();
  std::string dir = image_dir;
  if (dir.empty()) dir = fs::path(annotations_json).parent_path().string();
  if (dir.empty()) dir = ".";
  return parse_coco(ss.str(), annotations_json, dir, opt);
}

CocoDataset parse_coco(const std::string& text, const std::string& source, const std::string& image_dir,
                       const CocoOptions& opt) {
  CocoDataset ds;
  ds.source = source;
  for (auto& c : opt.class_names) ds.class_names.push_back(class_display_name(c));
  Reader rd{source, image_dir.empty() ? std::string(".") : image_dir, opt, ds};
  if (opt.class_names.empty()) rd.fail("no class names configured");

  json root;
  try {
    root = json::parse(text);
  } catch (const json::exception& e) {  // parse_error, and out_of_range for a number too large for a double (1e309)
    rd.fail(std::string("malformed JSON: ") + e.what());
  }
  if (!root.is_object()) rd.fail("the top level must be a JSON object with images, annotations and categories, not " + json_type(root));

  // --- categories ------------------------------------------------------------------------------
  if (!root.contains("categories") || !root["categories"].is_array())
    rd.fail("'categories' is missing or not an array");
  struct Cat {
    std::string name;
    int cls;
  };
  std::map<int64_t, Cat> cats;
  std::vector<bool> class_seen(opt.class_names.size(), false);
  {
    size_t idx = 0;
    for (const auto& c : root["categories"]) {
      const std::string where = "categories[" + std::to_string(idx++) + "]";
      if (!c.is_object()) rd.fail(where + " is not an object");
      auto id = c.contains("id") ? as_int(c["id"]) : std::nullopt;
      if (!id) rd.fail(where + ": 'id' is missing or not an integer");
      if (!c.contains("name") || !c["name"].is_string()) rd.fail(where + " (category id " + std::to_string(*id) + "): 'name' is missing or not a string");
      if (cats.count(*id)) rd.fail("category id " + std::to_string(*id) + " is defined twice");
      const std::string name = c["name"].get<std::string>();
      const int cls = match_class(opt.class_names, name);
      if (cls >= 0) class_seen[cls] = true;
      cats[*id] = Cat{name, cls};
    }
  }

  // --- images ----------------------------------------------------------------------------------
  if (!root.contains("images") || !root["images"].is_array()) rd.fail("'images' is missing or not an array");
  std::unordered_map<int64_t, size_t> image_index;  // id -> index into ds.images
  std::set<int64_t> skipped_images;
  {
    size_t idx = 0;
    for (const auto& im : root["images"]) {
      const std::string pos = "images[" + std::to_string(idx++) + "]";
      if (!im.is_object()) rd.fail(pos + " is not an object");
      auto id = im.contains("id") ? as_int(im["id"]) : std::nullopt;
      if (!id) rd.fail(pos + ": 'id' is missing or not an integer");
      if (!im.contains("file_name") || !im["file_name"].is_string())
        rd.fail("image id " + std::to_string(*id) + " (" + pos + "): 'file_name' is missing or not a string");
      if (image_index.count(*id) || skipped_images.count(*id)) rd.fail("image id " + std::to_string(*id) + " is defined twice");
      ImageRecord rec;
      rec.id = *id;
      rec.file_name = im["file_name"].get<std::string>();
      const std::string where = "image id " + std::to_string(rec.id) + " '" + rec.file_name + "'";
      auto dim = [&](const char* key) -> int {
        if (!im.contains(key) || im[key].is_null()) return 0;
        auto v = as_int(im[key]);
        if (!v) rd.fail(where + ": '" + key + "' is not an integer");
        return static_cast<int>(std::clamp<int64_t>(*v, -1, 1 << 30));
      };
      rec.width = dim("width");
      rec.height = dim("height");
      bool found = true;
      rec.path = rd.resolve(rec.file_name, &found);
      if (!found) {
        const std::string msg = where + ": image file not found (looked for '" + rec.path + "')";
        if (opt.missing_images_fatal) rd.fail(msg);
        rd.warn(msg + "; image skipped");
        skipped_images.insert(rec.id);
        continue;
      }
      if (opt.check_images) {
        std::optional<cv::Size> sz = read_image_size(rec.path);
        if (!sz) {
          std::error_code ec;
          const auto bytes = fs::file_size(rec.path, ec);
          if (!ec && bytes == 0) {
            rd.warn(where + ": image file '" + rec.path + "' is empty (0 bytes); image skipped");
            skipped_images.insert(rec.id);
            continue;
          }
          // Not a format whose header we read: ask the decoder.
          cv::Mat m = cv::imread(rec.path, cv::IMREAD_COLOR);
          if (m.empty() || m.cols == 0 || m.rows == 0) {
            rd.warn(where + ": image file '" + rec.path + "' is not a readable image (corrupt or unsupported); image skipped");
            skipped_images.insert(rec.id);
            continue;
          }
          sz = m.size();
        }
        if (rec.width <= 0 || rec.height <= 0) {
          if (im.contains("width") || im.contains("height"))
            rd.warn(where + ": width/height " + std::to_string(rec.width) + "x" + std::to_string(rec.height) +
                    " in the annotation file; using the image file's size " + std::to_string(sz->width) + "x" +
                    std::to_string(sz->height));
          rec.width = sz->width;
          rec.height = sz->height;
        } else if (!((sz->width == rec.width && sz->height == rec.height) ||
                     (sz->width == rec.height && sz->height == rec.width))) {  // swapped: EXIF rotation
          rd.warn(where + ": the image file is " + std::to_string(sz->width) + "x" + std::to_string(sz->height) +
                  " but the annotation file says " + std::to_string(rec.width) + "x" + std::to_string(rec.height) +
                  "; image skipped");
          skipped_images.insert(rec.id);
          continue;
        }
      }
      if (rec.width <= 0 || rec.height <= 0) {
        rd.warn(where + ": zero-size image (" + std::to_string(rec.width) + "x" + std::to_string(rec.height) +
                "); image skipped");
        skipped_images.insert(rec.id);
        continue;
      }
      image_index[rec.id] = ds.images.size();
      ds.images.push_back(std::move(rec));
    }
  }

  // --- annotations -----------------------------------------------------------------------------
  std::map<int64_t, std::vector<int64_t>> unknown_cat_anns, unmapped_cat_anns;
  std::vector<int64_t> unknown_image_anns;
  std::set<int64_t> seen_ann_ids;
  if (!root.contains("annotations") || root["annotations"].is_null()) {
    rd.warn("no 'annotations' array: every image is a background image");
  } else if (!root["annotations"].is_array()) {
    rd.fail("'annotations' is not an array");
  } else {
    size_t idx = 0;
    for (const auto& a : root["annotations"]) {
      const size_t ai = idx++;
      if (!a.is_object()) rd.fail("annotations[" + std::to_string(ai) + "] is not an object");
      auto idv = a.contains("id") ? as_int(a["id"]) : std::nullopt;
      if (a.contains("id") && !idv) rd.fail("annotations[" + std::to_string(ai) + "]: 'id' is not an integer");
      const int64_t ann_id = idv ? *idv : static_cast<int64_t>(ai);
      const std::string where = Reader::ann_where(ann_id, idv.has_value(), ai);
      if (idv && !seen_ann_ids.insert(*idv).second) rd.warn(where + ": annotation id used twice");

      auto img_id = a.contains("image_id") ? as_int(a["image_id"]) : std::nullopt;
      if (!img_id) rd.fail(where + ": 'image_id' is missing or not an integer");
      auto cat_id = a.contains("category_id") ? as_int(a["category_id"]) : std::nullopt;
      if (!cat_id) rd.fail(where + ": 'category_id' is missing or not an integer");

      bool crowd = false;
      if (a.contains("iscrowd") && !a["iscrowd"].is_null()) {
        const json& c = a["iscrowd"];
        if (c.is_boolean()) crowd = c.get<bool>();
        else if (auto v = as_int(c)) crowd = *v != 0;
        else rd.fail(where + ": 'iscrowd' must be 0 or 1");
      }

      // Types are checked for every annotation, skipped or not: a malformed file is an error.
      std::optional<std::array<double, 4>> bbox;
      if (a.contains("bbox") && !a["bbox"].is_null()) {
        const json& b = a["bbox"];
        if (!b.is_array() || b.size() != 4) rd.fail(where + ": 'bbox' must be [x, y, width, height]");
        std::array<double, 4> v{};
        for (int k = 0; k < 4; ++k) {
          if (!b[k].is_number()) rd.fail(where + ": 'bbox' must hold 4 numbers");
          v[k] = b[k].get<double>();
        }
        bbox = v;
      }
      double area_field = -1;
      if (a.contains("area") && !a["area"].is_null()) {
        if (!a["area"].is_number()) rd.fail(where + ": 'area' is not a number");
        area_field = a["area"].get<double>();
      }

      enum class SegKind { None, Polygons, RleList, RleString } kind = SegKind::None;
      std::vector<std::vector<float>> polys;
      std::vector<uint32_t> rle_counts;
      std::string rle_string;
      int rle_h = 0, rle_w = 0;
      if (a.contains("segmentation") && !a["segmentation"].is_null()) {
        const json& s = a["segmentation"];
        if (s.is_array()) {
          if (!s.empty()) {
            kind = SegKind::Polygons;
            auto read_poly = [&](const json& p, size_t pi) {
              if (!p.is_array()) rd.fail(where + ": segmentation[" + std::to_string(pi) + "] is not a list of numbers");
              std::vector<float> xy;
              xy.reserve(p.size());
              for (const auto& v : p) {
                if (!v.is_number()) rd.fail(where + ": segmentation[" + std::to_string(pi) + "] holds a " + json_type(v) + ", not a number");
                xy.push_back(v.get<float>());
              }
              polys.push_back(std::move(xy));
            };
            if (s[0].is_number()) read_poly(s, 0);  // a single flat polygon (some writers)
            else
              for (size_t pi = 0; pi < s.size(); ++pi) read_poly(s[pi], pi);
          }
        } else if (s.is_object()) {
          if (!s.contains("counts") || !s.contains("size"))
            rd.fail(where + ": RLE segmentation needs 'counts' and 'size'");
          const json& sz = s["size"];
          if (!sz.is_array() || sz.size() != 2 || !as_int(sz[0]) || !as_int(sz[1]))
            rd.fail(where + ": RLE 'size' must be [height, width]");
          rle_h = static_cast<int>(std::clamp<int64_t>(*as_int(sz[0]), -1, 1 << 30));
          rle_w = static_cast<int>(std::clamp<int64_t>(*as_int(sz[1]), -1, 1 << 30));
          const json& c = s["counts"];
          if (c.is_string()) {
            kind = SegKind::RleString;
            rle_string = c.get<std::string>();
          } else if (c.is_array()) {
            kind = SegKind::RleList;
            rle_counts.reserve(c.size());
            for (const auto& v : c) {
              auto n = as_int(v);
              if (!n || *n < 0 || *n > static_cast<int64_t>(UINT32_MAX))
                rd.fail(where + ": RLE 'counts' must be non-negative integers");
              rle_counts.push_back(static_cast<uint32_t>(*n));
            }
          } else {
            rd.fail(where + ": RLE 'counts' must be a list of integers or a compressed string");
          }
        } else {
          rd.fail(where + ": 'segmentation' must be a list of polygons or an RLE object, not " + json_type(s));
        }
      }

      // Semantic checks: skip with a warning.
      auto it = image_index.find(*img_id);
      if (it == image_index.end()) {
        if (!skipped_images.count(*img_id)) unknown_image_anns.push_back(ann_id);
        continue;
      }
      ImageRecord& rec = ds.images[it->second];
      const std::string where_img = where + " of image '" + rec.file_name + "'";
      auto cit = cats.find(*cat_id);
      if (cit == cats.end()) {
        if (opt.unknown_categories_fatal) rd.fail(where_img + ": category_id " + std::to_string(*cat_id) + " is not defined in 'categories'");
        unknown_cat_anns[*cat_id].push_back(ann_id);
        continue;
      }
      if (cit->second.cls < 0) {
        if (opt.unknown_categories_fatal)
          rd.fail(where_img + ": category " + std::to_string(*cat_id) + " '" + cit->second.name + "' is not one of the model's classes");
        unmapped_cat_anns[*cat_id].push_back(ann_id);
        continue;
      }

      Instance inst;
      inst.ann_id = ann_id;
      inst.class_id = cit->second.cls;
      inst.category_id = *cat_id;
      inst.iscrowd = crowd;
      const int W = rec.width, H = rec.height;
      cv::Rect mask_box;
      double mask_area = 0;
      bool skip = false;

      if (kind == SegKind::Polygons) {
        bool warned_range = false;
        for (size_t pi = 0; pi < polys.size(); ++pi) {
          auto& xy = polys[pi];
          const std::string pw = where_img + ": polygon " + std::to_string(pi);
          if (xy.size() % 2 != 0) {
            rd.warn(pw + " has an odd number of coordinates (" + std::to_string(xy.size()) + "); polygon dropped");
            continue;
          }
          if (xy.size() < 6) {
            rd.warn(pw + " has fewer than 3 points; polygon dropped");
            continue;
          }
          float minx = xy[0], maxx = xy[0], miny = xy[1], maxy = xy[1];
          for (size_t k = 0; k < xy.size(); k += 2) {
            minx = std::min(minx, xy[k]);
            maxx = std::max(maxx, xy[k]);
            miny = std::min(miny, xy[k + 1]);
            maxy = std::max(maxy, xy[k + 1]);
          }
          const float tol = opt.out_of_range_tolerance;
          const bool out = minx < -tol || miny < -tol || maxx > W + tol || maxy > H + tol;
          Rle r = rle_from_polygon(xy, H, W);
          const uint64_t pa = rle_area(r);
          if (pa == 0) {
            if (maxx <= 0 || maxy <= 0 || minx >= W || miny >= H)
              rd.warn(pw + " lies entirely outside the " + std::to_string(W) + "x" + std::to_string(H) + " image (x " +
                      fmt_num(minx) + ".." + fmt_num(maxx) + ", y " + fmt_num(miny) + ".." + fmt_num(maxy) + "); polygon dropped");
            else
              rd.warn(pw + " covers no pixel (zero area); polygon dropped");
            continue;
          }
          if (out && !warned_range) {
            rd.warn(pw + " is out of range: points span x " + fmt_num(minx) + ".." + fmt_num(maxx) + ", y " +
                    fmt_num(miny) + ".." + fmt_num(maxy) + " in a " + std::to_string(W) + "x" + std::to_string(H) +
                    " image; clipped to the image");
            warned_range = true;
          }
          mask_box = mask_box.area() ? (mask_box | rle_bbox(r)) : rle_bbox(r);
          mask_area += static_cast<double>(pa);
          inst.polygons.push_back(std::move(xy));
        }
        if (inst.polygons.empty()) {
          rd.warn(where_img + ": no usable polygon; annotation skipped");
          skip = true;
        }
      } else if (kind == SegKind::RleList || kind == SegKind::RleString) {
        if (rle_h != H || rle_w != W) {
          rd.warn(where_img + ": RLE size [" + std::to_string(rle_h) + ", " + std::to_string(rle_w) +
                  "] does not match the image's [height, width] [" + std::to_string(H) + ", " + std::to_string(W) +
                  "]; annotation skipped");
          skip = true;
        } else {
          Rle r;
          r.height = H;
          r.width = W;
          bool ok = true;
          if (kind == SegKind::RleString) {
            try {
              r = rle_from_string(rle_string, H, W);
            } catch (const std::invalid_argument& e) {
              rd.warn(where_img + ": " + e.what() + "; annotation skipped");
              ok = false;
            }
          } else {
            r.counts = std::move(rle_counts);
          }
          if (ok) {
            const uint64_t total = rle_total(r);
            if (total != static_cast<uint64_t>(H) * static_cast<uint64_t>(W)) {
              rd.warn(where_img + ": RLE counts sum to " + std::to_string(total) + ", not height*width = " +
                      std::to_string(static_cast<uint64_t>(H) * W) + "; annotation skipped");
              ok = false;
            }
          }
          if (ok) {
            mask_area = static_cast<double>(rle_area(r));
            mask_box = rle_bbox(r);
            if (mask_area == 0) {
              rd.warn(where_img + ": RLE mask is empty; annotation skipped");
              ok = false;
            } else {
              inst.rle = std::move(r);
            }
          }
          skip = !ok;
        }
      }
      if (skip) continue;

      bool have_box = false;
      if (bbox) {
        const auto& b = *bbox;
        if (std::isfinite(b[0]) && std::isfinite(b[1]) && b[2] > 0 && b[3] > 0 && std::isfinite(b[2]) && std::isfinite(b[3])) {
          const double x1 = std::clamp(b[0], 0.0, double(W)), y1 = std::clamp(b[1], 0.0, double(H));
          const double x2 = std::clamp(b[0] + b[2], 0.0, double(W)), y2 = std::clamp(b[1] + b[3], 0.0, double(H));
          if (x2 > x1 && y2 > y1) {
            inst.box[0] = float(x1), inst.box[1] = float(y1), inst.box[2] = float(x2), inst.box[3] = float(y2);
            have_box = true;
          } else if (!inst.has_mask()) {
            rd.warn(where_img + ": bbox [" + fmt_num(b[0]) + ", " + fmt_num(b[1]) + ", " + fmt_num(b[2]) + ", " +
                    fmt_num(b[3]) + "] lies outside the " + std::to_string(W) + "x" + std::to_string(H) + " image; annotation skipped");
            continue;
          }
        } else if (!inst.has_mask()) {
          rd.warn(where_img + ": bbox [" + fmt_num(b[0]) + ", " + fmt_num(b[1]) + ", " + fmt_num(b[2]) + ", " +
                  fmt_num(b[3]) + "] has zero or negative size and there is no segmentation; annotation skipped");
          continue;
        }
      }
      if (!have_box) {
        if (!inst.has_mask()) {
          rd.warn(where_img + ": neither a segmentation nor a bbox; annotation skipped");
          continue;
        }
        inst.box[0] = float(mask_box.x), inst.box[1] = float(mask_box.y);
        inst.box[2] = float(mask_box.x + mask_box.width), inst.box[3] = float(mask_box.y + mask_box.height);
      }
      inst.area = area_field >= 0 ? float(area_field)
                                  : (inst.has_mask() ? float(mask_area)
                                                     : (inst.box[2] - inst.box[0]) * (inst.box[3] - inst.box[1]));
      rec.instances.push_back(std::move(inst));
    }
  }

  for (auto& [cid, anns] : unknown_cat_anns)
    rd.warn("category_id " + std::to_string(cid) + " is not defined in 'categories': " + std::to_string(anns.size()) +
            " annotation(s) skipped (annotation id " + ids_list(anns) + ")");
  for (auto& [cid, anns] : unmapped_cat_anns) {
    std::string classes;
    for (size_t i = 0; i < ds.class_names.size(); ++i) classes += (i ? ", " : "") + ds.class_names[i];
    rd.warn("category " + std::to_string(cid) + " '" + cats[cid].name + "' is not one of the model's classes (" + classes +
            "): " + std::to_string(anns.size()) + " annotation(s) skipped (annotation id " + ids_list(anns) + ")");
  }
  if (!unknown_image_anns.empty())
    rd.warn(std::to_string(unknown_image_anns.size()) + " annotation(s) refer to an image id not in 'images'; skipped (annotation id " +
            ids_list(unknown_image_anns) + ")");
  for (size_t c = 0; c < class_seen.size(); ++c)
    if (!class_seen[c]) rd.warn("no category maps to class '" + ds.class_names[c] + "'");

  if (!opt.keep_images_without_instances)
    ds.images.erase(std::remove_if(ds.images.begin(), ds.images.end(), [](const ImageRecord& r) { return r.instances.empty(); }),
                    ds.images.end());
  return ds;
}

// --- rasterisation ---------------------------------------------------------------------------------

RegionMask rasterize_instance_region(const Instance& inst, int width, int height) {
  RegionMask out;
  if (width <= 0 || height <= 0) return out;
  if (inst.rle) {
    const Rle& r = *inst.rle;
    if (r.height == height && r.width == width) return rle_to_region(r);
    cv::Mat full = rle_to_mask(r), scaled;
    if (full.empty()) return out;
    cv::resize(full, scaled, cv::Size(width, height), 0, 0, cv::INTER_NEAREST);
    out.roi = mask_bbox(scaled);
    if (out.roi.area()) out.mask = scaled(out.roi).clone();
    return out;
  }
  if (inst.polygons.empty()) return out;
  std::vector<Rle> rles;
  rles.reserve(inst.polygons.size());
  cv::Rect box;
  for (const auto& p : inst.polygons) {
    rles.push_back(rle_from_polygon(p, height, width));
    const cv::Rect b = rle_bbox(rles.back());
    if (b.area()) box = box.area() ? (box | b) : b;
  }
  if (box.area() == 0) return out;
  out.roi = box;
  out.mask = cv::Mat::zeros(box.height, box.width, CV_8UC1);
  for (const auto& r : rles) rle_paint(r, out.mask, box);
  return out;
}

cv::Mat rasterize_instance(const Instance& inst, int width, int height) {
  cv::Mat m = cv::Mat::zeros(std::max(height, 0), std::max(width, 0), CV_8UC1);
  RegionMask r = rasterize_instance_region(inst, width, height);
  if (!r.empty()) r.mask.copyTo(m(r.roi));
  return m;
}

cv::Mat rasterize_instance(const Instance& inst, int native_width, int native_height, int out_width, int out_height) {
  if (out_width == native_width && out_height == native_height) return rasterize_instance(inst, native_width, native_height);
  if (inst.rle) {
    cv::Mat full = rasterize_instance(inst, native_width, native_height), out;
    if (full.empty() || out_width <= 0 || out_height <= 0) return cv::Mat::zeros(std::max(out_height, 0), std::max(out_width, 0), CV_8UC1);
    cv::resize(full, out, cv::Size(out_width, out_height), 0, 0, cv::INTER_NEAREST);
    return out;
  }
  Instance scaled = inst;
  const float sx = float(out_width) / float(native_width), sy = float(out_height) / float(native_height);
  for (auto& p : scaled.polygons)
    for (size_t k = 0; k + 1 < p.size(); k += 2) {
      p[k] *= sx;
      p[k + 1] *= sy;
    }
  return rasterize_instance(scaled, out_width, out_height);
}

std::vector<cv::Mat> rasterize_class_masks(const ImageRecord& img, int num_classes, int out_width, int out_height) {
  const int w = out_width > 0 ? out_width : img.width, h = out_height > 0 ? out_height : img.height;
  std::vector<cv::Mat> masks;
  for (int c = 0; c < num_classes; ++c) masks.push_back(cv::Mat::zeros(h, w, CV_8UC1));
  for (const auto& inst : img.instances) {
    if (inst.class_id < 0 || inst.class_id >= num_classes || !inst.has_mask()) continue;
    cv::Mat m = rasterize_instance(inst, img.width, img.height, w, h);
    cv::bitwise_or(masks[inst.class_id], m, masks[inst.class_id]);
  }
  return masks;
}

std::vector<ClassBox> instance_boxes(const ImageRecord& img, int out_width, int out_height, bool include_crowd) {
  const float sx = out_width > 0 ? float(out_width) / img.width : 1.f;
  const float sy = out_height > 0 ? float(out_height) / img.height : 1.f;
  std::vector<ClassBox> out;
  for (const auto& inst : img.instances) {
    if (inst.iscrowd && !include_crowd) continue;
    out.push_back({inst.class_id, inst.box[0] * sx, inst.box[1] * sy, inst.box[2] * sx, inst.box[3] * sy});
  }
  return out;
}

}  // namespace aerolite::data
