// Nice-number axis ticks (aerolite/plot_axis.h), the one tick function of the training plots and
// the warning plots: steps 1, 2 or 5 x 10^k, at most the asked number of intervals, the smallest
// such step, and labels with enough digits that no two ticks print the same.
#include <catch2/catch.hpp>
#include <algorithm>
#include <cmath>
#include <random>
#include <set>
#include <stdexcept>
#include <string>

#include "aerolite/plot_axis.h"

using namespace aerolite;

namespace {
std::vector<std::string> labels(const AxisTicks& t) {
  std::vector<std::string> v;
  for (double x : t.values) v.push_back(t.label(x));
  return v;
}
using L = std::vector<std::string>;

// The mantissa of a nice step: 1, 2 or 5 (times a power of ten); 0 otherwise.
int mantissa(double step) {
  const double m = step / std::pow(10.0, std::floor(std::log10(step) + 1e-9));
  for (int k : {1, 2, 5})
    if (std::abs(m - k) < 1e-9 * k) return k;
  return 0;
}
}  // namespace

TEST_CASE("nice ticks: the axes that printed repeated or odd labels", "[plots]") {
  // Training lr axis (0.0001 .. 0.001) printed 0.001 / 0.001 / 0.000.
  const AxisTicks lr = nice_ticks(0.0001, 0.001, 4);
  CHECK(lr.step == Approx(0.0005));
  CHECK(labels(lr) == L{"0.0000", "0.0005", "0.0010"});
  CHECK(nice_ticks(0.0001, 0.001, 9).step == Approx(0.0001));
  CHECK(labels(nice_ticks(0.0001, 0.001, 9)) ==
        L{"0.0001", "0.0002", "0.0003", "0.0004", "0.0005", "0.0006", "0.0007", "0.0008", "0.0009", "0.0010"});
  // Epoch axis 1 .. 16 printed 4.75 / 8.50: whole epochs now, inside the range only.
  const AxisTicks ep = nice_ticks(1, 16, 5, /*expand=*/false);
  CHECK(ep.lo == 1);
  CHECK(ep.hi == 16);
  CHECK(labels(ep) == L{"5", "10", "15"});
  CHECK(labels(nice_ticks(1, 16, 8, false)) == L{"2", "4", "6", "8", "10", "12", "14", "16"});
  // Warning AWD axis 0 .. 13 printed 0 / 3 / 5 / 8; 0 .. 0.48 s.
  CHECK(labels(nice_ticks(0, 13, 5)) == L{"0", "5", "10", "15"});
  CHECK(labels(nice_ticks(0, 0.48, 5)) == L{"0.0", "0.1", "0.2", "0.3", "0.4", "0.5"});
  CHECK(nice_ticks(0, 0.48, 5).hi == Approx(0.5));
  CHECK(labels(nice_ticks(0, 100, 5)) == L{"0", "20", "40", "60", "80", "100"});
  // A range across zero prints 0, not -0.
  CHECK(labels(nice_ticks(-0.3, 0.7, 6)) == L{"-0.4", "-0.2", "0.0", "0.2", "0.4", "0.6", "0.8"});
  CHECK(labels(nice_ticks(-0.3, 0.7, 5)) == L{"-0.5", "0.0", "0.5", "1.0"});  // 0.2 would need 6 intervals
  // Time axis of the timelines: 0 .. 47.3 s, 10 intervals at most.
  CHECK(labels(nice_ticks(0, 47.3, 10, false)) == L{"0", "5", "10", "15", "20", "25", "30", "35", "40", "45"});
}

TEST_CASE("nice ticks: properties on random ranges", "[plots]") {
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> exp10(-6, 6), u(0, 1);
  std::uniform_int_distribution<int> n(1, 10);
  for (int it = 0; it < 2000; ++it) {
    const double scale = std::pow(10.0, exp10(rng));
    double lo = (u(rng) * 2 - 1) * scale, hi = lo + u(rng) * scale + 1e-12 * scale;
    const int max_i = n(rng);
    const bool expand = it % 2 == 0;
    INFO("[" << lo << ", " << hi << "] max " << max_i << " expand " << expand);
    const AxisTicks t = nice_ticks(lo, hi, max_i, expand);
    REQUIRE(mantissa(t.step) != 0);
    // Covers the data in at most max_i steps, and the next smaller nice step would not.
    const double a = std::floor(lo / t.step + 1e-9), b = std::ceil(hi / t.step - 1e-9);
    const int allowed = lo < 0 && hi > 0 ? std::max(max_i, 2) : max_i;
    CHECK(b - a <= allowed);
    const int m = mantissa(t.step);
    const double smaller = m == 1 ? t.step / 2 : m == 2 ? t.step / 2 : t.step * 2 / 5;
    CHECK(std::ceil(hi / smaller - 1e-9) - std::floor(lo / smaller + 1e-9) > allowed);
    if (expand) {
      CHECK(t.lo <= lo);
      CHECK(t.hi >= hi);
      CHECK(t.values.front() == Approx(t.lo).margin(1e-12 * scale));
      CHECK(t.values.back() == Approx(t.hi).margin(1e-12 * scale));
    } else {
      CHECK(t.lo == lo);
      CHECK(t.hi == hi);
    }
    // Ticks are multiples of the step, one step apart; labels are distinct and read back exactly.
    std::set<std::string> seen;
    for (size_t i = 0; i < t.values.size(); ++i) {
      const double v = t.values[i];
      CHECK(std::abs(v / t.step - std::round(v / t.step)) < 1e-6);
      if (i) CHECK(v - t.values[i - 1] == Approx(t.step));
      const std::string s = t.label(v);
      CHECK(seen.insert(s).second);
      CHECK(std::stod(s) == Approx(v).margin(t.step * 1e-6));
    }
  }
}

TEST_CASE("nice ticks: degenerate and bad ranges", "[plots]") {
  CHECK(labels(nice_ticks(0, 0, 2)) == L{"-1", "0", "1"});
  const AxisTicks c = nice_ticks(5, 5, 2);  // widened by 10 %: 4.5 .. 5.5
  CHECK(c.lo <= 4.5);
  CHECK(c.hi >= 5.5);
  CHECK_THROWS_AS(nice_ticks(1, 0), std::invalid_argument);
  CHECK_THROWS_AS(nice_ticks(0, INFINITY), std::invalid_argument);
  CHECK_THROWS_AS(nice_ticks(0, NAN), std::invalid_argument);
  CHECK_THROWS_AS(nice_ticks(0, 1, 0), std::invalid_argument);
}
