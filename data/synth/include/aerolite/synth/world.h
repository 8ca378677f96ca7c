// The simulated world: a textured ground plane with roads, houses, a landing nest with a QR code,
// and distractors (cars, trees, white boxes, tanks, solar panels), all as 3D planar polygons.
//
// Scene generation works in two steps so that still images can control what is in view:
//   1. WorldBuilder::place_nests() decides the nest(s) and, for a roof nest, the supporting house;
//   2. WorldBuilder::populate() adds houses, roads and distractors, either exactly `houses_in_view`
//      visible houses for a known camera (still mode) or a neighbourhood filling a region (landing
//      mode), and WorldBuilder::build() turns the models into faces and textures.
#pragma once

#include "aerolite/synth/camera.h"
#include "aerolite/synth/geometry.h"
#include "aerolite/synth/look.h"
#include "aerolite/synth/qr.h"
#include "aerolite/synth/rng.h"

#include <opencv2/core.hpp>

#include <array>
#include <memory>
#include <string>
#include <vector>

namespace aerolite::synth {

// Surface classes (per-pixel material buffer: controls detail texture and wetness).
enum Material : uint8_t {
  kMatGround = 0, kMatRoad, kMatRoof, kMatWall, kMatNest, kMatQr, kMatCar, kMatTree, kMatBox, kMatPanel,
  kMatCount
};

enum class Lighting { Day, Overcast, LowLight, Night };
const char* lighting_name(Lighting l);
bool parse_lighting(const std::string& s, Lighting& out);

enum class SceneType { Urban, Suburban, Industrial, Rural };
const char* scene_name(SceneType t);

// Photographic conditions of one image / one landing video.
struct Conditions {
  Lighting lighting = Lighting::Day;
  double sun_azimuth = 0.6, sun_elevation = 0.9;  // radians (azimuth from east, counter-clockwise)
  double gain = 1.0;                              // global exposure (day/overcast/low light)
  cv::Vec3f tint{1, 1, 1};                        // BGR multipliers
  double saturation = 1.0, contrast = 1.0;
  double shadow_strength = 0.5;                   // darkening of cast shadows (0 = none)
  double shadow_blur = 0;                         // soft shadows (overcast), metres
  double ambient = 1.0;                           // night: ambient (moon/sky) level
  cv::Vec3f ambient_tint{1, 1, 1};
  bool floodlight = false;                        // night: spotlight on the landing area
  bool streetlights = false;
  bool downlight = false;                         // night: the drone's own light
  bool rain = false;
  double rain_density = 0;                        // streaks per megapixel
  double rain_alpha = 0.2;
  bool wet = false;
  bool fog = false;
  double fog_visibility = 1e9;                    // metres (extinction 3/visibility)
  cv::Vec3f fog_color{200, 200, 200};
  double noise_read = 1.5, noise_shot = 0.02;     // sensor noise (8-bit units; shot: sigma^2 per level)
  double psf_sigma = 0.6;                         // optics blur (pixels at 1280 px width)
  double vignette = 0.15;
  double exposure_time = 0.004;                   // seconds (motion blur in landing videos)
  double blur_px = 0, blur_angle = 0;             // still images: motion blur length/direction
  double jitter_blur_px = 0;                      // landing: vibration blur added to motion blur
  int jpeg_quality = 92;
  int lens_drops = 0;                             // raindrops on the lens
  // Camera family (issue 17); the defaults are neutral.
  cv::Vec3f white_balance{1, 1, 1};               // BGR gains after lighting (colour temperature error)
  double gamma = 1.0;                             // tone curve exponent on [0, 255]
  double defocus_px = 0;                          // disc blur radius (pixels at 1280 px width)
  double rolling_amp = 0, rolling_period = 0.3, rolling_phase = 0;  // row-wise exposure banding
  double rolling_ramp = 0;                        // exposure change from the top to the bottom row
};

// Samples conditions for a scene. forced: "" or one of day/overcast/low/night.
// With the camera family on, white balance, gamma, saturation, vignetting, noise, JPEG quality,
// defocus and rolling exposure are randomized too (wider ranges; rain and fog a little more often).
Conditions sample_conditions(Rng& rng, const std::string& forced_lighting, int rain /*-1 random, 0, 1*/,
                             int fog, int blur, const LookOptions& look = LookOptions());

struct Texture {
  std::vector<cv::Mat> levels;  // CV_8UC3, level 0 finest, each half the previous
  double mpp = 0.01;            // metres per texel at level 0
};

struct Face {
  std::vector<Vec3> pts;        // convex planar polygon in the world
  cv::Vec3f color{128, 128, 128};  // BGR albedo with sun shading baked in (flat faces)
  int texture = -1;             // index into World::textures, else flat colour
  Vec3 O, du, dv;               // texel (s, t) (continuous, level 0) <-> O + s*du + t*dv
  float shade = 1.f;            // multiplies the texture
  uint8_t material = kMatGround;
  bool cull = false;            // back-face culling with `normal`
  Vec3 normal{0, 0, 1};
  bool shadow = false;          // shadow polygon: darkens what is below
};

struct Object {
  std::vector<Face> faces;
  double sort_z = 0;            // painter's order: lowest first
  Vec3 bmin, bmax;              // world bounds (culling)
  void update_bounds();
};

// A specular highlight (sun glare on a glossy lid), added in image space around a world point.
struct Glare {
  Vec3 at;
  double radius = 0.2;          // metres
  float strength = 0.5f;        // added share of white at the centre
};

struct NestModel {
  // Appearance (nest family): the design decides proportions, wall bands and the top's look;
  // every design is one box (the label is its silhouette) whose top is the marker plane.
  NestDesign design = NestDesign::Box;
  NestColor color = NestColor::White;
  cv::Vec3f lid_color{216, 216, 216}, side_color{216, 216, 216};
  double weathering = 0;        // 0 clean .. 1 stained and dirty
  double frame = 0;             // open / hangar / pad: width of the frame around the deck (metres)
  double lid_raise = 0;         // open: the lid halves stand up along the long edges this high above
                                // the top (the silhouette box is this much taller than the top)
  // Marker (marker family): kind, a light backing square `quiet` modules wide around the symbol,
  // and what falls on it.
  MarkerKind marker = MarkerKind::Qr;
  int quiet = 0;                // modules of light margin printed around the symbol
  bool marker_shadow = false;   // a shadow band (mast, railing) across part of the marker
  double shadow_offset = 0, shadow_width = 0, shadow_angle = 0;  // band, in marker sides / radians
  int debris = 0;               // leaves / dirt patches over the marker (labels stay amodal)
  bool glare = false;
  Pt center;                    // centre of the box footprint
  double base_z = 0;            // height of the surface it stands on
  double yaw = 0;               // direction of the long side (radians from east)
  double length = 1.2, width = 0.6, height = 0.45;
  bool has_qr = true;
  bool lid_seam = false;        // two lid halves (the QR code then sits on one half)
  Pt qr_center;                 // QR centre on the lid (world xy)
  double qr_side = 0.4;
  double qr_yaw = 0;
  int qr_version = 2;
  QrGrid qr;
  double top_z() const { return base_z + height; }
  std::array<Vec3, 8> corners() const;     // bottom 4 (ccw) then top 4 (at top_z() + lid_raise)
  std::array<Vec3, 4> qr_corners() const;  // on the lid plane, ccw
  // Where a marker may be printed: the top minus the rim (box) or the frame (other designs).
  double deck_length() const;
  double deck_width() const;
  // Landing target: QR centre when the QR code is on the nest, else the lid centre (on the lid plane).
  Vec3 target() const;
};

enum class RoofType { Flat, Gable, Hip };

struct HouseModel {
  Pt center;
  double length = 10, width = 8, yaw = 0;  // footprint (long side along yaw)
  double eave_z = 4;                       // wall height (flat roof: roof surface height)
  double parapet = 0;                      // flat roofs: parapet height above the roof surface
  double parapet_w = 0.25;
  double ridge_z = 0;                      // gable/hip ridge height
  double overhang = 0;                     // gable/hip roof overhang
  RoofType roof = RoofType::Flat;
  int roof_style = 0;                      // texture style
  cv::Vec3f roof_color, wall_color;
  bool supports_nest = false;
  Poly footprint() const { return rect_corners(center, length, width, yaw); }
  double top_z() const { return roof == RoofType::Flat ? eave_z + parapet : ridge_z; }
  double roof_surface_z() const { return eave_z; }  // flat roofs: where things stand
  // Visible roof surfaces (flat: the outline at the parapet top; gable: 2 planes; hip: 4). The
  // House label is the convex hull of their projection (after near-plane clipping).
  std::vector<std::vector<Vec3>> roof_faces() const;
  // All 3D vertices of the building (silhouette tests).
  std::vector<Vec3> all_vertices() const;
};

struct BoxModel {     // generic box: white distractor boxes, AC units, containers
  Pt center;
  double base_z = 0, length = 1, width = 1, height = 0.8, yaw = 0;
  cv::Vec3f top_color, side_color;
  int decoration = 0;  // 0 plain, 1 fan (AC unit), 2 ribbed (container), 3 lid seam
  uint8_t material = kMatBox;
  std::array<Vec3, 8> corners() const;
};

struct CarModel {
  Pt center;
  double yaw = 0, length = 4.5, width = 1.8;
  cv::Vec3f color;
};

struct TreeModel {
  Pt center;
  double radius = 2.5, height = 6;
  cv::Vec3f color;
  uint64_t shape_seed = 0;
};

struct TankModel {  // cylinder (water tank)
  Pt center;
  double base_z = 0, radius = 0.8, height = 1.5;
  cv::Vec3f color;
};

struct PanelArray {  // solar panels on a flat roof
  Pt center;
  double base_z = 0, yaw = 0, panel_l = 1.7, panel_w = 1.0, tilt = 0.25;
  int rows = 2, cols = 4;
};

struct Road {
  Pt a, b;
  double width = 7;
  double sidewalk = 0;
  bool dirt = false;
  bool center_line = true;
};

// A flat item on a pitched roof plane (house family): solar panels, a roof window or the ridge
// tiles. (u0, u1) along the eave, (v0, v1) up the slope, as fractions of the plane (bilinear in its
// corners eave, eave, ridge, ridge), so it always lies inside the roof outline.
enum class SlopeKind { Panel, Window, RidgeCap };
struct SlopeItem {
  int house = 0, plane = 0;
  double u0 = 0, u1 = 0, v0 = 0, v1 = 0;
  SlopeKind kind = SlopeKind::Panel;
};

struct Pad {  // concrete landing pad under a ground nest, or a decoy pad without one (hard negative)
  Poly rect;
  int marking = 0;  // 0 none, 1 yellow border, 2 circle (no H: an H in a frame is a labelled marker kind)
  Pt center;
  double yaw = 0, size = 4;
};

struct ParkingLot {
  Pt center;
  double length = 20, width = 12, yaw = 0;
};

struct Field {
  Poly rect;
  double row_dir = 0, row_spacing = 0.8;
  cv::Vec3f c1, c2;
};

struct Light {
  Vec3 pos;
  Vec3 dir{0, 0, -1};      // unit, from the light
  double intensity = 1;    // illuminance at 1 m on axis
  double cos_inner = 0.9, cos_outer = 0.7;
  cv::Vec3f color{1, 1, 1};
};

struct World {
  // Ground texture: texel (s, t) <-> (gx0 + s*mpp, gy1 - t*mpp, 0).
  Texture ground;
  double gx0 = 0, gy1 = 0;
  std::vector<Texture> textures;
  std::vector<Object> objects;  // sorted by sort_z
  std::vector<HouseModel> houses;
  std::vector<NestModel> nests;
  std::vector<BoxModel> boxes;
  std::vector<CarModel> cars;
  std::vector<TreeModel> trees;
  std::vector<TankModel> tanks;
  std::vector<PanelArray> panels;
  std::vector<Road> roads;
  std::vector<Pad> pads;
  std::vector<ParkingLot> lots;
  std::vector<Field> fields;
  std::vector<Light> lights;
  std::vector<SlopeItem> slope_items;
  std::vector<Poly> water;       // ponds drawn into the ground texture (ground family, "water")
  std::vector<Glare> glares;
  GroundKind ground_kind = GroundKind::Mixed;  // ground family: dominant ground material
  // Surface grain (issue 17): a model trained on grainy ground and clean roofs learned "grain =
  // ground, clean = roof" and flooded the clean lawns of another renderer with House. So the ground
  // family draws how grainy the ground is (1 = the original mottling and grain, 0.03 = clean)
  // and the house family how stained the roofs are (0 = the original clean roofs).
  float ground_grain = 1.f;
  float roof_grime = 0.f;
  LookOptions look;
  SceneType type = SceneType::Urban;
  double grid_yaw = 0;  // orientation of the street grid
  bool nest_on_roof = false;
  Conditions cond;
};

struct PopulateOptions {
  // Still mode: the camera, and the exact number of labelled houses in its view (a roof nest's
  // house counts). Landing mode: view = nullptr, the region is filled with `landing_houses`.
  const Camera* view = nullptr;
  int houses_in_view = 0;
  int landing_houses = 6;
  Pt region_center{0, 0};
  double region_half = 50;          // populate [c - h, c + h]^2
  // Landing mode: an object at horizontal distance d from the nest must stay below
  // nest top + max(0, d - clear_radius), so the descending (and possibly drifting) camera never
  // goes into anything. clear_radius = largest deviation + margin.
  double clear_radius = 6.5;
  double max_top_z = 1e9;           // still mode: nothing reaches above this (camera height - margin)
  double min_house_px = 300;        // still mode: minimum visible area of a labelled house
  double distractor_density = 1;    // scales cars / trees / boxes
};

class WorldBuilder {
 public:
  WorldBuilder(uint64_t seed, SceneType type, const Conditions& cond, const LookOptions& look = LookOptions());
  // n_nests: 0, 1 or 2. qr_printed per nest.
  void place_nests(int n_nests, bool on_roof, const std::array<bool, 2>& qr_printed, bool landing);
  // Returns false when the constraints could not be met (the caller retries with another camera).
  bool populate(const PopulateOptions& opt);
  // Generates textures and faces. The ground texture covers [x0,x1]x[y0,y1] at `ground_mpp`
  // (capped at 2048 texels per side).
  std::unique_ptr<World> build(double x0, double y0, double x1, double y1, double ground_mpp,
                               double detail_mpp);
  World& world() { return *w_; }
  Rng& rng() { return rng_; }

 private:
  struct Occ { Poly poly; double top; int kind; };
  struct Area {          // what populate() fills
    Poly poly;
    cv::Rect2d box;
    double m2 = 0, half = 0;  // area, half the larger side of `box`
    Pt c;                     // centre of `box`
  };
  // Occupancy kinds (bit mask for free_xy).
  enum : int { kOHouse = 1, kORoad = 2, kOPad = 4, kONest = 8, kOCar = 16, kOTree = 32, kOBox = 64, kORoof = 128, kOLot = 256, kOWater = 512 };
  bool free_xy(const Poly& p, int blocking_kinds) const;
  void add_occ(const Poly& p, double top, int kind) { occ_.push_back({p, top, kind}); }
  bool height_ok(const Poly& p, double top, const PopulateOptions& opt, bool support = false) const;
  bool view_clear(const std::vector<Vec3>& pts, const PopulateOptions& opt, bool check_houses) const;
  HouseModel random_house(Pt center, double yaw, bool force_flat, bool landing);
  bool view_area(const PopulateOptions& opt, Area& a) const;
  Pt random_in(const Area& a, double grow);
  void add_roads(const Area& area);
  bool add_houses(const PopulateOptions& opt, const Area& area);
  void add_fields(const Area& area);
  void add_roof_items(size_t house_index, const PopulateOptions& opt);
  void add_ground_items(const PopulateOptions& opt, const Area& area);
  void add_car(const PopulateOptions& opt, Pt c, double yaw);
  void add_parking_lot(const PopulateOptions& opt, const Area& area);
  void add_road_cars(const PopulateOptions& opt, const Area& area);
  void add_ground_boxes(const PopulateOptions& opt, const Area& area);
  void add_trees(const PopulateOptions& opt, const Area& area);
  void add_lights(const PopulateOptions& opt, const Poly& area);
  void add_slope_items(size_t house_index);
  void add_decoy_pads(const Pt& center, const cv::Rect2d& bounds);
  void add_water(const Pt& center, const cv::Rect2d& bounds);
  std::unique_ptr<World> w_;
  Rng rng_;
  double grid_yaw_ = 0;
  std::vector<Occ> occ_;
};

// Labels ------------------------------------------------------------------------------------------

enum Class { kNest = 0, kQr = 1, kHouse = 2 };
const char* class_name(int cls);        // "nest", "qrcode", "house"
const char* coco_category_name(int cls);  // "Nest", "QRcode", "House"

struct Instance {
  int cls = 0;
  int ref = 0;       // index of the nest / house in the world
  Poly polygon;      // clipped to the image, rounded to 0.01 px
  cv::Rect2d bbox;   // extent of `polygon`
  double area = 0;   // area of `polygon`
};

struct LabelOptions {
  double qr_min_px = 8;        // a QR code is labelled when its shortest projected side is >= this
  double qr_min_visible = 0.5; // ... and at least this share of it is inside the image
  double min_area = 16;        // px^2, any instance
  double min_side = 2;         // px, bbox width and height
};

// Unclipped projected outlines (empty when behind the camera).
Poly project_hull(const Camera& cam, const std::vector<Vec3>& pts);
Poly project_nest(const Camera& cam, const NestModel& n);
Poly project_qr(const Camera& cam, const NestModel& n);

std::vector<Instance> compute_labels(const World& w, const Camera& cam, const LabelOptions& opt);

// Rounds coordinates to 0.01 px and derives bbox/area; false when degenerate.
bool finalize_polygon(Poly poly, double W, double H, Instance& out);

}  // namespace aerolite::synth
