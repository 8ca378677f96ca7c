// A QR-like module grid: the real function patterns of a QR symbol of the given version (three
// finder patterns with separators, timing patterns, the alignment pattern, the dark module) and
// random data/format modules. Not decodable, but it looks and measures like a printed QR code.
#pragma once

#include "aerolite/synth/rng.h"

#include <cstdint>
#include <vector>

namespace aerolite::synth {

struct QrGrid {
  int n = 0;                   // modules per side (17 + 4 * version)
  std::vector<uint8_t> dark;   // n*n, row-major, 1 = dark module
  bool at(int r, int c) const { return dark[static_cast<size_t>(r) * n + c] != 0; }
  // Dark modules merged into horizontal runs: (row, col_begin, col_end_exclusive).
  struct Run { int row, c0, c1; };
  std::vector<Run> runs() const;
};

// version 1..6.
QrGrid make_qr(int version, Rng& rng);
// Other square fiducials (marker family): an ArUco-like grid of bits x bits random cells inside a
// one-module dark border (bits 4..6), and an AprilTag-like 6x6 data grid inside a dark border
// (8 modules; the tag's white border is the printed quiet zone).
QrGrid make_aruco(int bits, Rng& rng);
QrGrid make_apriltag(Rng& rng);
// Two fiducials of another build: a Data Matrix-like grid (side 10..18, even: the solid L finder along
// the left and bottom edges, the alternating clock track along the top and right, random data), and
// an Aztec-like one (compact, 1..4 layers: 15..27 modules; a square bullseye of rings at the centre,
// orientation marks at its corners, random data around it).
QrGrid make_datamatrix(int n, Rng& rng);
QrGrid make_aztec(int layers, Rng& rng);
// Two bordered marks that carry no random bits: a helipad-like H in a dark frame (side 7..13, odd: the
// one-module frame, a light margin, uprights `bar` modules wide (1..2, 2 from side 11) and a centred
// cross bar 2*bar-1 modules thick), and a target of
// nested square rings (side 7..15, odd: dark and light rings of one module from the border inward, so
// the centre is dark or light by the side; at sides 9 and 13 it is the Aztec-like bullseye, so an
// aztec hold-out should exclude rings too). They teach "a dark-bordered square on the lid" without
// the random grid inside, which is what the held-out ArUco/AprilTag-like kinds add.
QrGrid make_hpad(int n, int bar);
QrGrid make_rings(int n);

}  // namespace aerolite::synth
