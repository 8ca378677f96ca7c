// Every block kind on its own: a graph of the image, a 1x1 conv to 8 channels and the block. The
// training executor (float64, eval) is the reference; the inference executor must match it unfused
// and with its fusion passes, in float32 and float64; in training mode every parameter the block
// declares gets a gradient (none declared and unused). A block kind without an example here fails
// the registry test, and so does a primitive that no block exercises. (What a block computes is
// checked against PyTorch on the whole network in test_model.cpp's fixtures.)
#include <catch2/catch.hpp>

#include <set>

#include "aerolite/infer_model.h"
#include "aerolite/program.h"
#include "aerolite/train_model.h"
#include "model_util.h"
#include "nn/ops.h"
#include "test_util.h"

using namespace aerolite;
using testutil::lively_weights;
using testutil::rel_error;

namespace {

constexpr int64_t kC = 8;  // channels into the block

// The block under test, reading `pre` (the 8-channel conv): its fields as a graph builder sets them.
// No default: a new NodeKind without an example here is a -Wswitch warning and a test failure.
bool example_block(NodeKind kind, bool variant, Node* n) {
  n->kind = kind;
  n->name = "block";
  n->inputs = {1};
  n->c1 = n->c2 = kC;
  switch (kind) {
    case NodeKind::ConvBnAct: n->c2 = 16, n->k = 3, n->s = variant ? 2 : 1, n->p = 1; return true;
    case NodeKind::ConvBias: n->c2 = 5; return true;
    case NodeKind::DeformBnAct: n->c2 = 16, n->k = 3, n->s = 2, n->p = 1, n->modulated = !variant; return true;
    case NodeKind::ChannelAttn:
    case NodeKind::SpatialAttn:
    case NodeKind::Upsample: return true;
    case NodeKind::MaxPool: n->k = 5, n->p = 2; return true;
    case NodeKind::Concat: n->inputs = {1, 0}, n->c2 = kC + 3; return true;
    case NodeKind::Add: n->inputs = {1, 1}; return true;
    case NodeKind::Input:
    case NodeKind::count: return false;
  }
  return false;
}

Graph example_graph(const Node& block) {
  Graph g;
  Node input;
  input.name = "input";
  input.c2 = 3;
  Node pre;
  pre.kind = NodeKind::ConvBnAct;
  pre.name = "pre";
  pre.inputs = {0};
  pre.c1 = 3, pre.c2 = kC;
  g.nodes = {input, pre, block};
  g.outputs = {2};
  g.output_names = {"out"};
  return g;
}

std::vector<NodeKind> block_kinds() {
  std::vector<NodeKind> ks;
  for (int i = 1; i < static_cast<int>(NodeKind::count); ++i) ks.push_back(static_cast<NodeKind>(i));
  return ks;
}

void check_block(const Node& block) {
  const Graph g = example_graph(block);
  nn::GradContext ctx(2, 21);
  const Weights w = lively_weights(g, ctx);
  const nn::Tensor x = ctx.uniform({2, 3, 32, 32}, 0, 1);
  nn::Tensor ref;
  {
    TrainModel tm(g, w, nn::DType::F64);
    nn::NoGradGuard ng(ctx);
    ref = tm.forward(ctx, nn::Var(x.to(nn::DType::F64)), false)[0].value();
  }
  auto v = ref.to_vector();
  REQUIRE(*std::max_element(v.begin(), v.end()) - *std::min_element(v.begin(), v.end()) > 1e-2);
  for (nn::DType dt : {nn::DType::F32, nn::DType::F64})
    for (bool fuse : {false, true}) {
      InferOptions io;
      io.dtype = dt;
      io.fuse_bn = io.fuse_layers = fuse;
      const nn::Tensor y = InferModel(g, w, io).run(ctx, x)[0];
      INFO(nn::dtype_name(dt) << (fuse ? " fused" : " unfused"));
      REQUIRE(y.shape() == ref.shape());
      CHECK(rel_error(y, ref) <= (dt == nn::DType::F64 ? 1e-12 : 1e-5));
    }
  // Training mode: every declared parameter of the block reaches the loss.
  TrainModel tm(g, w, nn::DType::F64);
  nn::Var out = tm.forward(ctx, nn::Var(x.to(nn::DType::F64)), true)[0];
  nn::Var r(ctx.uniform(out.value().shape(), -1, 1).to(nn::DType::F64));
  ctx.backward(nn::sum(ctx, nn::mul(ctx, out, r)));
  for (const auto& [name, p] : tm.parameters()) {
    INFO("grad of " << name);
    REQUIRE(p.grad().defined());
    auto gv = p.grad().to_vector();
    CHECK(std::any_of(gv.begin(), gv.end(), [](double d) { return d != 0.0; }));
  }
}

}  // namespace

TEST_CASE("every block kind: inference (fused, unfused; f32, f64) equals the training executor", "[model][blocks]") {
  for (NodeKind kind : block_kinds())
    for (bool variant : {false, true}) {
      Node block;
      if (!example_block(kind, variant, &block)) continue;
      INFO(node_kind_name(kind) << (variant ? " (variant)" : ""));
      check_block(block);
    }
}

TEST_CASE("registry: every block kind has an example, every primitive runs in one", "[model][blocks]") {
  std::set<PrimKind> seen;
  for (NodeKind kind : block_kinds()) {
    Node block;
    INFO(node_kind_name(kind));
    CHECK(example_block(kind, false, &block));
    CHECK(std::string(node_kind_name(kind)) != "?");
    for (bool variant : {false, true})
      if (example_block(kind, variant, &block))
        for (const Prim& p : lower(example_graph(block)).prims) seen.insert(p.kind);
  }
  for (int i = 0; i < static_cast<int>(PrimKind::count); ++i) {
    INFO("primitive " << prim_kind_name(static_cast<PrimKind>(i)));
    CHECK(seen.count(static_cast<PrimKind>(i)) == 1);
  }
}

// The worked example of docs/ADDING_A_BLOCK.md: SpatialAttn's definition in blocks.cpp declares one
// parameter and emits these primitives, with these shapes and FLOPs.
TEST_CASE("the SpatialAttn block lowers to the primitives docs/ADDING_A_BLOCK.md shows", "[model][blocks]") {
  Node block;
  REQUIRE(example_block(NodeKind::SpatialAttn, false, &block));
  const Graph g = example_graph(block);
  const Program prog = lower(g);
  std::vector<std::string> kinds;
  for (size_t i = 0; i < prog.prims.size(); ++i)
    if (prog.prims[i].node == 2) kinds.push_back(prim_kind_name(prog.prims[i].kind));
  CHECK(kinds == std::vector<std::string>{"channel_mean_max", "conv2d", "sigmoid", "mul"});
  REQUIRE(prog.node_params[2].size() == 1);
  const ParamSpec& p = prog.params[static_cast<size_t>(prog.node_params[2][0])];
  CHECK(p.name == "block.conv.weight");
  CHECK(p.shape == nn::Shape{1, 2, 1, 1});
  const auto shapes = g.infer_shapes(1, 32, 32);
  CHECK(shapes[2] == nn::Shape{1, kC, 32, 32});
  CHECK(g.node_flops(shapes)[2] == 32.0 * 32 * (3 * kC + 4));  // mean + max over C, 1x1 conv 2->1, mul
}
