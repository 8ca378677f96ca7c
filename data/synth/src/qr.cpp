#include "aerolite/synth/qr.h"

#include <algorithm>
#include <cstdlib>

#include <stdexcept>

namespace aerolite::synth {

std::vector<QrGrid::Run> QrGrid::runs() const {
  std::vector<Run> out;
  for (int r = 0; r < n; ++r) {
    int c = 0;
    while (c < n) {
      if (!at(r, c)) { ++c; continue; }
      int e = c;
      while (e < n && at(r, e)) ++e;
      out.push_back({r, c, e});
      c = e;
    }
  }
  return out;
}

QrGrid make_qr(int version, Rng& rng) {
  if (version < 1 || version > 6) throw std::invalid_argument("make_qr: version must be 1..6");
  QrGrid g;
  g.n = 17 + 4 * version;
  const int n = g.n;
  g.dark.assign(static_cast<size_t>(n) * n, 0);
  std::vector<uint8_t> fixed(static_cast<size_t>(n) * n, 0);
  auto set = [&](int r, int c, bool d) {
    if (r < 0 || c < 0 || r >= n || c >= n) return;
    g.dark[static_cast<size_t>(r) * n + c] = d ? 1 : 0;
    fixed[static_cast<size_t>(r) * n + c] = 1;
  };
  auto finder = [&](int r0, int c0) {
    for (int r = -1; r <= 7; ++r)
      for (int c = -1; c <= 7; ++c) {
        const bool in = r >= 0 && r <= 6 && c >= 0 && c <= 6;
        bool d = false;
        if (in) {
          const bool ring = r == 0 || r == 6 || c == 0 || c == 6;
          const bool core = r >= 2 && r <= 4 && c >= 2 && c <= 4;
          d = ring || core;
        }
        set(r0 + r, c0 + c, d);  // r/c = -1 or 7 is the light separator
      }
  };
  finder(0, 0);
  finder(0, n - 7);
  finder(n - 7, 0);
  for (int i = 8; i < n - 8; ++i) {
    set(6, i, i % 2 == 0);
    set(i, 6, i % 2 == 0);
  }
  if (version >= 2) {
    const int a = n - 7;  // single alignment pattern centre for versions 2..6
    for (int r = -2; r <= 2; ++r)
      for (int c = -2; c <= 2; ++c) {
        const bool ring = r == -2 || r == 2 || c == -2 || c == 2;
        set(a + r, a + c, ring || (r == 0 && c == 0));
      }
  }
  set(4 * version + 9, 8, true);  // the dark module
  // Random format information and data modules.
  for (int r = 0; r < n; ++r)
    for (int c = 0; c < n; ++c)
      if (!fixed[static_cast<size_t>(r) * n + c]) g.dark[static_cast<size_t>(r) * n + c] = rng.chance(0.5) ? 1 : 0;
  return g;
}

namespace {
// n x n modules: dark border ring, random interior (at least a quarter and at most three quarters
// dark, like real dictionaries which avoid near-uniform codes).
QrGrid bordered_grid(int n, Rng& rng) {
  QrGrid g;
  g.n = n;
  g.dark.assign(static_cast<size_t>(n) * n, 1);
  const int inner = (n - 2) * (n - 2);
  for (;;) {
    int dark = 0;
    for (int r = 1; r < n - 1; ++r)
      for (int c = 1; c < n - 1; ++c) dark += g.dark[static_cast<size_t>(r) * n + c] = rng.chance(0.5) ? 1 : 0;
    if (4 * dark >= inner && 4 * dark <= 3 * inner) return g;
  }
}
}  // namespace

QrGrid make_aruco(int bits, Rng& rng) {
  if (bits < 4 || bits > 6) throw std::invalid_argument("make_aruco: bits must be 4..6");
  return bordered_grid(bits + 2, rng);
}

QrGrid make_apriltag(Rng& rng) { return bordered_grid(8, rng); }

QrGrid make_datamatrix(int n, Rng& rng) {
  if (n < 10 || n > 18 || n % 2) throw std::invalid_argument("make_datamatrix: side must be 10, 12, ... 18");
  QrGrid g;
  g.n = n;
  g.dark.assign(static_cast<size_t>(n) * n, 0);
  for (int r = 0; r < n; ++r)
    for (int c = 0; c < n; ++c) {
      uint8_t d;
      if (c == 0 || r == n - 1) d = 1;              // the solid L: left column, bottom row
      else if (r == 0) d = c % 2 == 0;               // the clock track along the top ...
      else if (c == n - 1) d = (n - 1 - r) % 2 == 0;  // ... and down the right side
      else d = rng.chance(0.5) ? 1 : 0;
      g.dark[static_cast<size_t>(r) * n + c] = d;
    }
  return g;
}

QrGrid make_aztec(int layers, Rng& rng) {
  if (layers < 1 || layers > 4) throw std::invalid_argument("make_aztec: layers must be 1..4");
  QrGrid g;
  g.n = 11 + 4 * layers;
  const int n = g.n, m = n / 2;
  g.dark.assign(static_cast<size_t>(n) * n, 0);
  for (int r = 0; r < n; ++r)
    for (int c = 0; c < n; ++c) {
      const int d = std::max(std::abs(r - m), std::abs(c - m));  // ring of the bullseye
      g.dark[static_cast<size_t>(r) * n + c] = d <= 4 ? (d % 2 == 0) : rng.chance(0.5) ? 1 : 0;
    }
  // The orientation marks on the ring around the bullseye (the mode message between them stays random):
  // three dark modules at its top-left corner, two at the top-right, one at the bottom-right, none at the
  // bottom-left.
  auto set = [&](int r, int c, bool v) { g.dark[static_cast<size_t>(m + r) * n + (m + c)] = v ? 1 : 0; };
  set(-5, -5, true), set(-5, -4, true), set(-4, -5, true);
  set(-5, 5, true), set(-4, 5, true), set(-5, 4, false);
  set(5, 5, true), set(4, 5, false), set(5, 4, false);
  set(5, -5, false), set(4, -5, false), set(5, -4, false);
  return g;
}

QrGrid make_hpad(int n, int bar) {
  if (n < 7 || n > 13 || n % 2 == 0) throw std::invalid_argument("make_hpad: side must be 7, 9, ... 13");
  // Side 4*bar+3 at least: two uprights, the gap between them and the margin keep one module each.
  if (bar < 1 || bar > 2 || n < 4 * bar + 3)
    throw std::invalid_argument("make_hpad: bar must be 1 (side >= 7) or 2 (side >= 11)");
  QrGrid g;
  g.n = n;
  g.dark.assign(static_cast<size_t>(n) * n, 0);
  const int m = n / 2, lo = 2, hi = n - 3;  // the H spans rows and columns lo..hi, inside the frame and margin
  for (int r = 0; r < n; ++r)
    for (int c = 0; c < n; ++c) {
      const bool frame = r == 0 || c == 0 || r == n - 1 || c == n - 1;
      const bool inside = r >= lo && r <= hi && c >= lo && c <= hi;
      const bool bars = c < lo + bar || c > hi - bar;   // the two uprights, bar wide
      const bool cross = std::abs(r - m) <= bar - 1;  // the cross bar, 2*bar-1 thick, centred
      g.dark[static_cast<size_t>(r) * n + c] = frame || (inside && (bars || cross)) ? 1 : 0;
    }
  return g;
}

QrGrid make_rings(int n) {
  if (n < 7 || n > 15 || n % 2 == 0) throw std::invalid_argument("make_rings: side must be 7, 9, ... 15");
  QrGrid g;
  g.n = n;
  g.dark.assign(static_cast<size_t>(n) * n, 0);
  const int m = n / 2;
  for (int r = 0; r < n; ++r)
    for (int c = 0; c < n; ++c) {
      const int ring = m - std::max(std::abs(r - m), std::abs(c - m));  // 0 = the border
      g.dark[static_cast<size_t>(r) * n + c] = ring % 2 == 0 ? 1 : 0;
    }
  return g;
}

}  // namespace aerolite::synth
