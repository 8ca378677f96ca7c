// Landing deviation decision (paper Algorithm 1, SPEC section 4) and alert confirmation.
//
// Dependency-free on purpose (standard library only, no OpenCV, no nn tensors): the embedded build
// runs exactly this code. The geometry it needs (convex hull, minimum-area rectangle by rotating
// calipers, point in polygon, outline of a binary mask) is implemented here.
//
// Coordinates are crop pixels, continuous: pixel (col i, row j) covers [i, i+1) x [j, j+1), so a
// 640x640 crop has its vision center at (320, 320) and a box (x1,y1,x2,y2) uses the same frame as
// aerolite::Detection. docs/WARNING.md describes the rule and every choice made where the SPEC is silent.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace aerolite {

struct Detection;  // aerolite/postprocess.h (only referenced here, so this header stays tensor-free)

// Class indices of the model (models/include/aerolite/model_config.h). Other classes are ignored.
enum : int { kClassNest = 0, kClassQr = 1, kClassHouse = 2 };

using Point2 = std::array<float, 2>;

// ---------------------------------------------------------------------------------------------
// Geometry (computed in double internally)

// Convex hull by Andrew's monotone chain: counter-clockwise in a y-up frame (clockwise as drawn
// in image coordinates), first vertex the lowest x (then lowest y), no repeated and no collinear
// vertices. Fewer than 3 distinct points come back as they are (deduplicated, sorted).
std::vector<Point2> convex_hull(std::vector<Point2> pts);

struct RotatedRect {
  double cx = 0, cy = 0;  // center
  double w = 0, h = 0;    // w along `angle`, h across it
  double angle = 0;       // radians, direction of the side of length w
  std::array<Point2, 4> corners{};
  double longer() const { return w > h ? w : h; }
  double shorter() const { return w > h ? h : w; }
  double area() const { return w * h; }
};

// Minimum-area enclosing rectangle: rotating calipers over the convex hull (one side of the
// optimum lies on a hull edge; four monotone pointers give O(n) after the hull). Degenerate input:
// no point -> all zero; one point -> zero-size at the point; collinear points -> h = 0, w = extent.
RotatedRect min_area_rect(const std::vector<Point2>& pts);

// Even-odd point-in-polygon test; points on the boundary (within 1e-9 px) count as inside.
// Works for any simple polygon (convex or not); fewer than 3 vertices -> false.
bool point_in_polygon(const std::vector<Point2>& poly, double x, double y);

// Outline of a binary mask: the convex hull of the pixel squares of every pixel with
// prob[y * width + x] > threshold inside the window [x0, x1) x [y0, y1) (clipped to the image).
// Only the leftmost and rightmost pixel of each row contribute corners (the hull of a union of
// unit squares is the hull of those rows' extreme corners), so the cost is one pass over the window.
// A full window gives its exact rectangle, e.g. pixels 10..19 -> x from 10 to 20. Empty -> {}.
std::vector<Point2> mask_outline(const float* prob, int width, int height, float threshold, int x0, int y0,
                                 int x1, int y1);

// ---------------------------------------------------------------------------------------------
// Per-frame observation

struct ObservedObject {
  int cls = 0;
  float score = 1.f;
  float box[4] = {0, 0, 0, 0};  // x1, y1, x2, y2
  std::vector<Point2> mask_polygon;  // optional outline of the instance mask (>= 3 vertices to be used)
};

struct FrameObservation {
  int width = 0, height = 0;  // crop size; vision center = (width/2, height/2)
  std::vector<ObservedObject> objects;
};

// (a) Predictions of one image. mask_probs: nullptr (boxes only) or nc per-class probability maps
// of the crop, contiguous (nc, height, width), e.g. sigmoid of the seg logits (passing the logits
// themselves with mask_threshold 0 is equivalent). Instance mask = its class's map cropped to the
// detection box (columns floor(x1)..ceil(x2)-1, rows likewise, as the validator crops; SPEC
// section 1); pixels > mask_threshold; outline = mask_outline(). A detection whose cropped mask is
// empty keeps an empty polygon (the decision then falls back to its box). Detection::image is ignored.
FrameObservation observe_predictions(const std::vector<Detection>& dets, int width, int height,
                                     const float* mask_probs = nullptr, int nc = 3, float mask_threshold = 0.5f);

// (b) Ground-truth instances. polygons: COCO style, each x0,y0,x1,y1,... in crop pixels after
// subtracting (offset_x, offset_y) (the center-crop origin in native pixels; 0 when the annotation
// is already in crop pixels). Outline = convex hull of all polygon vertices, so ground truth and
// predictions go through the same geometry; no polygon -> box only. Score is 1.
struct GtInstance {
  int cls = 0;
  float box[4] = {0, 0, 0, 0};  // x1, y1, x2, y2
  std::vector<std::vector<float>> polygons;
};
FrameObservation observe_ground_truth(const std::vector<GtInstance>& gt, int width, int height, float offset_x = 0,
                                      float offset_y = 0);

// ---------------------------------------------------------------------------------------------
// Decision (SPEC section 4)

// Which decision the warning system makes per frame: the paper's memoryless Algorithm 1 (decide())
// or the same rule with memory of the landing (LandingMemory, landing_memory.h; the default).
enum class WarningRule { Paper, Memory };

struct DeviationConfig {
  double delta = 0.5;          // threshold on d / l
  int confirm_frames = 3;      // AlertConfirmer: consecutive deviating decisions before an alert
  double nest_qr_ratio = 4.0;  // nest length / QR side, for frames with only a QR code
  float min_score = 0.25f;     // objects below this score are ignored
  // LandingMemory only (landing_memory.h, docs/WARNING.md "Decision with memory"):
  WarningRule rule = WarningRule::Memory;
  double coast_s = 0.5;                 // a lost target is coasted on its track for at most this long
  double landing_reset_after_s = 30.0;  // forget the landing after this long without the target; 0 = never
  double gate_l = 1.0;                  // a sighting farther than this many nest lengths from the track is an outlier
};

struct Decision {
  bool deviating = true;
  // Coasting and TargetLost come from LandingMemory only: the target was seen earlier in the landing.
  enum class Case { NestOrQr, HousesOnly, Nothing, Coasting, TargetLost } rule = Case::Nothing;
  double d = 0;      // |vision center - target| in pixels
  double l = 0;      // nest length in pixels (NestOrQr; Coasting: the track's)
  double ratio = 0;  // d / l (NestOrQr and Coasting only)
  // NestOrQr: landing target; Coasting: its predicted position; TargetLost: its last track position;
  // HousesOnly: center of the chosen house box; Nothing: vision center.
  float target[2] = {0, 0};
  bool center_in_house = false;
  int nest = -1, qr = -1, house = -1;  // indices into FrameObservation::objects of the objects used (-1: none)
  bool qr_in_nest = false;
  double since_seen_s = -1;  // Coasting / TargetLost: seconds since the target was last seen (else -1)
  std::string reason;  // one line for logs and overlays
};

// Step by step (SPEC section 4; the choices where it is silent are marked "choice"):
// (1) any nest or QR code with score >= min_score:
//     nest = the highest-scoring nest (choice); qr = the highest-scoring QR code whose box center
//     lies inside the nest (its mask polygon, or its box without one), else the highest-scoring QR.
//     target = center of that QR box if it lies inside the nest, else the nest box center, else
//     (no nest) the QR box center. Centers are box centers (choice: the detection branch gives the
//     location, the mask gives shape and size).
//     l = longer side of the nest's minimum-area rectangle of its mask polygon (longer box side
//     without a polygon); with only a QR code: the QR's longer side (same rule) * nest_qr_ratio.
//     deviating iff d / l > delta (strict). l == 0 (degenerate box): ratio = +inf if d > 0 else 0.
// (2) else, any house: not deviating iff the vision center lies inside some house polygon (box
//     without one); boundary counts as inside.
// (3) else: deviating (the target left the crop).
// Memoryless: cfg.rule is not looked at (LandingMemory selects).
Decision decide(const FrameObservation& obs, const DeviationConfig& cfg);
// "nest_or_qr", "houses_only", "nothing", "coasting", "target_lost" (JSON lines and alerts).
const char* case_name(Decision::Case c);
// The decision rests on a d / l ratio (a target seen, or coasted on its track).
inline bool has_ratio(const Decision& d) { return d.rule == Decision::Case::NestOrQr || d.rule == Decision::Case::Coasting; }

// ---------------------------------------------------------------------------------------------
// Alert confirmation with hysteresis.
// update() is called once per decision (under the real-time protocol: once per processed frame;
// frames skipped while the model was busy are not new evidence). It returns true exactly on the
// decision where an alert fires: the deviating state has now been seen for confirm_frames
// consecutive decisions and no alert is active. The alert then stays active (no repeated alerts)
// until the state has been not-deviating for confirm_frames consecutive decisions, which re-arms
// it; any deviating decision in between restarts that count. confirm_frames = 1 fires on the first
// deviating decision and re-arms on the first clean one. confirm_frames < 1 throws.
class AlertConfirmer {
 public:
  explicit AlertConfirmer(int confirm_frames);
  bool update(bool deviating);
  bool alert_active() const { return active_; }
  void reset();
  int confirm_frames() const { return n_; }

 private:
  int n_;
  int dev_run_ = 0, ok_run_ = 0;
  bool active_ = false;
};

}  // namespace aerolite
