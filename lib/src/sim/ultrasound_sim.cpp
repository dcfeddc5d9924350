// B-mode simulation: tissue-fixed hashed scatterers, Gaussian PSF, envelope, attenuation, log
// compression (docs/ultrasound.md).
#include "mcscan/sim/ultrasound_sim.h"

#include <algorithm>
#include <climits>
#include <cmath>
#include <limits>
#if defined(__x86_64__) && defined(__GNUC__)
#include <immintrin.h>
#endif
#include <opencv2/imgproc.hpp>

#include "mcscan/core/error.h"
#include "mcscan/geometry/transforms.h"
#include "mcscan/ultrasound/chain.h"
#include "mcscan/ultrasound/ncc.h"

namespace mcscan::sim {
namespace {

inline std::uint64_t fmix64(std::uint64_t h) {
  h ^= h >> 33;
  h *= 0xff51afd7ed558ccdULL;
  h ^= h >> 33;
  h *= 0xc4ceb9fe1a85ec53ULL;
  h ^= h >> 33;
  return h;
}

// Complex reflectivity of the scatterer at lattice node (x, y, z): uniform in [-1, 1]^2.
inline void node(std::int64_t x, std::int64_t y, std::int64_t z, std::uint64_t seed, float& re, float& im) {
  const std::uint64_t h = fmix64(static_cast<std::uint64_t>(x) * 0x9E3779B97F4A7C15ULL +
                                 static_cast<std::uint64_t>(y) * 0xC2B2AE3D27D4EB4FULL +
                                 static_cast<std::uint64_t>(z) * 0x165667B19E3779F9ULL + seed);
  constexpr float k = 1.0f / 2147483648.0f;
  re = static_cast<float>(static_cast<std::int32_t>(h & 0xffffffffu)) * k;
  im = static_cast<float>(static_cast<std::int32_t>(h >> 32)) * k;
}

constexpr double kFwhmToSigma = 1.0 / 2.354820045;

#if defined(__x86_64__) && defined(__GNUC__)
#define MCSCAN_US_AVX2 1
// The elevation slices (at most 8) of one image column as the lanes of AVX2 vectors: lane k is
// the scalar loop's slice k (the same double steps through the lattice, the same float
// operations in the same order, no FMA), and the slices' weighted samples are added in slice
// order starting from 0, as the scalar loop adds them into the zeroed image: the same bits.
// g0: the slices' first lattice positions (x, y, z, 8 each; unused lanes copy lane 0);
// col: 2 floats (re, im) a depth sample, written for j0 <= j < na.
// w * trilinear interpolation of the 8 corners (n[corner][lane]) at t (x, y, z) per lane, as
// the scalar loop: a + t (b - a) along x, then y, then z.
__attribute__((target("avx2"))) inline void trilinear8(const float (&n)[8][8], const __m256 (&t)[3], __m256 w, float* out) {
  __m256 v[8];
  for (int c = 0; c < 8; ++c) v[c] = _mm256_load_ps(n[c]);
  for (int a = 0, m = 8; a < 3; ++a, m /= 2)
    for (int c = 0; c < m / 2; ++c) v[c] = _mm256_add_ps(v[2 * c], _mm256_mul_ps(t[a], _mm256_sub_ps(v[2 * c + 1], v[2 * c])));
  _mm256_store_ps(out, _mm256_mul_ps(w, v[0]));
}

// node() for the 8 corners of the cells at fl (lattice x, y, z floors, one lane each) of the
// lanes set in `changed`, 8 lanes at a time with AVX-512 64-bit multiplies: the same integer
// hash ((x + dx) C1 = x C1 + dx C1 mod 2^64), the same float conversions.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wuninitialized"  // GCC 12's AVX-512 headers (_mm512_undefined)
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
__attribute__((target("avx2,avx512f,avx512dq,avx512vl"))) void corners_avx512(const double (&fl)[3][8], int changed,
                                                                            std::uint64_t seed, float (&nr)[8][8], float (&ni)[8][8]) {
  const __m512i c1 = _mm512_set1_epi64(static_cast<long long>(0x9E3779B97F4A7C15ULL));
  const __m512i c2 = _mm512_set1_epi64(static_cast<long long>(0xC2B2AE3D27D4EB4FULL));
  const __m512i c3 = _mm512_set1_epi64(static_cast<long long>(0x165667B19E3779F9ULL));
  const __m512i x = _mm512_cvttpd_epi64(_mm512_loadu_pd(fl[0])), y = _mm512_cvttpd_epi64(_mm512_loadu_pd(fl[1])),
                z = _mm512_cvttpd_epi64(_mm512_loadu_pd(fl[2]));
  const __m512i base = _mm512_add_epi64(_mm512_add_epi64(_mm512_add_epi64(_mm512_mullo_epi64(x, c1), _mm512_mullo_epi64(y, c2)),
                                                         _mm512_mullo_epi64(z, c3)),
                                        _mm512_set1_epi64(static_cast<long long>(seed)));
  const __m512i k1 = _mm512_set1_epi64(static_cast<long long>(0xff51afd7ed558ccdULL));
  const __m512i k2 = _mm512_set1_epi64(static_cast<long long>(0xc4ceb9fe1a85ec53ULL));
  const __m256 k = _mm256_set1_ps(1.0f / 2147483648.0f);
  const __mmask8 m = static_cast<__mmask8>(changed);
  for (int c = 0; c < 8; ++c) {
    __m512i h = base;
    if (c & 1) h = _mm512_add_epi64(h, c1);
    if (c & 2) h = _mm512_add_epi64(h, c2);
    if (c & 4) h = _mm512_add_epi64(h, c3);
    h = _mm512_xor_si512(h, _mm512_srli_epi64(h, 33));  // fmix64
    h = _mm512_mullo_epi64(h, k1);
    h = _mm512_xor_si512(h, _mm512_srli_epi64(h, 33));
    h = _mm512_mullo_epi64(h, k2);
    h = _mm512_xor_si512(h, _mm512_srli_epi64(h, 33));
    const __m256 re = _mm256_mul_ps(_mm256_cvtepi32_ps(_mm512_cvtepi64_epi32(h)), k);
    const __m256 im = _mm256_mul_ps(_mm256_cvtepi32_ps(_mm512_cvtepi64_epi32(_mm512_srli_epi64(h, 32))), k);
    _mm256_mask_storeu_ps(nr[c], m, re);
    _mm256_mask_storeu_ps(ni[c], m, im);
  }
}
#pragma GCC diagnostic pop

__attribute__((target("avx2"))) void column_slices_avx2(const double (&g0)[3][8], const double (&gstep)[3], const float (&w)[8],
                                                       int ne, int j0, int na, std::uint64_t seed, bool avx512, float* col) {
  __m256d g[3][2], cell[3][2];
  for (int a = 0; a < 3; ++a)
    for (int h = 0; h < 2; ++h) {
      g[a][h] = _mm256_loadu_pd(&g0[a][4 * h]);
      cell[a][h] = _mm256_set1_pd(std::numeric_limits<double>::quiet_NaN());  // no cell yet
    }
  const __m256d step[3] = {_mm256_set1_pd(gstep[0]), _mm256_set1_pd(gstep[1]), _mm256_set1_pd(gstep[2])};
  const __m256 wv = _mm256_loadu_ps(w);
  const int lanes = (1 << ne) - 1;
  alignas(32) float nr[8][8] = {}, ni[8][8] = {};  // [corner][lane]
  alignas(32) double fl[3][8];
  alignas(32) float pr[8], pi[8];
  for (int j = j0; j < na; ++j) {
    __m256d f[3][2];
    int changed = 0;
    for (int h = 0; h < 2; ++h) {
      __m256d m = _mm256_setzero_pd();
      for (int a = 0; a < 3; ++a) {
        f[a][h] = _mm256_floor_pd(g[a][h]);
        m = _mm256_or_pd(m, _mm256_cmp_pd(f[a][h], cell[a][h], _CMP_NEQ_UQ));
        cell[a][h] = f[a][h];
      }
      changed |= _mm256_movemask_pd(m) << (4 * h);
    }
    changed &= lanes;
    if (changed) {
      for (int a = 0; a < 3; ++a) {
        _mm256_store_pd(&fl[a][0], f[a][0]);
        _mm256_store_pd(&fl[a][4], f[a][1]);
      }
      if (avx512) {
        corners_avx512(fl, changed, seed, nr, ni);
      } else {
        for (int l = 0; l < 8; ++l) {
        if (!(changed & (1 << l))) continue;
        const auto x = static_cast<std::int64_t>(fl[0][l]), y = static_cast<std::int64_t>(fl[1][l]), z = static_cast<std::int64_t>(fl[2][l]);
        for (int c = 0; c < 8; ++c) node(x + (c & 1), y + ((c >> 1) & 1), z + (c >> 2), seed, nr[c][l], ni[c][l]);
        }
      }
    }
    __m256 t[3];
    for (int a = 0; a < 3; ++a)
      t[a] = _mm256_set_m128(_mm256_cvtpd_ps(_mm256_sub_pd(g[a][1], f[a][1])), _mm256_cvtpd_ps(_mm256_sub_pd(g[a][0], f[a][0])));
    trilinear8(nr, t, wv, pr);
    trilinear8(ni, t, wv, pi);
    float sr = 0.0f, si = 0.0f;
    for (int k = 0; k < ne; ++k) {
      sr += pr[k];
      si += pi[k];
    }
    col[2 * j] = sr;
    col[2 * j + 1] = si;
    for (int a = 0; a < 3; ++a)
      for (int h = 0; h < 2; ++h) g[a][h] = _mm256_add_pd(g[a][h], step[a]);
  }
}
#endif

}  // namespace

void UltrasoundSimOptions::validate() const {
  probe.validate();
  if (!(scatterer_lattice_mm > 0.01 && scatterer_lattice_mm < 2.0))
    throw InvalidArgument("scatterer_lattice_mm", "must be in (0.01, 2)");
  if (!(tgc_fraction >= 0 && tgc_fraction <= 1)) throw InvalidArgument("tgc_fraction", "must be in [0, 1]");
  if (!(noise_level >= 0 && noise_level < 10)) throw InvalidArgument("noise_level", "must be in [0, 10)");
  if (!(contact_tolerance_mm >= 0 && contact_tolerance_mm < 10))
    throw InvalidArgument("contact_tolerance_mm", "must be in [0, 10)");
  if (!std::isfinite(gain_db)) throw InvalidArgument("gain_db", "must be finite");
  if (elevation_samples < 1 || elevation_samples > 9) throw InvalidArgument("elevation_samples", "must be in [1, 9]");
}

Phantom Phantom::from_scene(const Scene& scene, bool extras, double boundary_echo) {
  Phantom p;
  p.height_mm = [&scene](double x, double y) { return scene.height_mm(x, y); };
  for (const Tumour& t : scene.tumours()) {
    Inclusion in;
    in.surface_from_inclusion = t.surface_from_tumour;
    in.radii_mm = t.radii_mm;
    in.echogenicity = t.echogenicity;
    in.boundary_echo = boundary_echo;
    p.inclusions.push_back(in);
  }
  if (!extras) return p;
  // An anechoic cyst (r 3 mm, 7 mm deep) and a vessel (an anechoic tube with bright walls, 5 mm
  // deep) on the organ, at the first grid positions clear of the tumours.
  auto clear = [&](const Eigen::Vector3d& c, double r) {
    for (const Tumour& t : scene.tumours())
      if ((t.surface_from_tumour.translation() - c).norm() < r + t.radii_mm.maxCoeff() + 2.0) return false;
    return true;
  };
  bool have_cyst = false, have_vessel = false;
  for (double y = -14; y <= 14 && !(have_cyst && have_vessel); y += 2)
    for (double x = -18; x <= 18 && !(have_cyst && have_vessel); x += 2) {
      if (!scene.on_tissue(x, y)) continue;
      if (!have_cyst) {
        const Eigen::Vector3d c(x, y, scene.height_mm(x, y) - 7.0);
        if (clear(c, 3.0)) {
          Inclusion cyst;
          cyst.surface_from_inclusion.translation() = c;
          cyst.radii_mm = Eigen::Vector3d(3.0, 3.0, 3.0);
          cyst.echogenicity = 0.03;
          cyst.boundary_echo = 0.8;
          cyst.boundary_mm = 0.3;
          p.inclusions.push_back(cyst);
          have_cyst = true;
          continue;
        }
      }
      if (!have_vessel && std::abs(y) > 6) {
        const Eigen::Vector3d c(x, y, scene.height_mm(x, y) - 5.0);
        bool ok = true;
        for (double s = -12; s <= 12; s += 3) ok = ok && clear(c + Eigen::Vector3d(s * 0.8, s * 0.6, 0), 1.5);
        for (const Inclusion& in : p.inclusions)
          if (in.echogenicity < 0.1 && (in.surface_from_inclusion.translation() - c).norm() < 8) ok = false;
        if (ok) {
          Inclusion v;
          v.surface_from_inclusion.linear() = Eigen::AngleAxisd(std::atan2(0.6, 0.8), Eigen::Vector3d::UnitZ()).toRotationMatrix();
          v.surface_from_inclusion.translation() = c;
          v.radii_mm = Eigen::Vector3d(15.0, 1.2, 1.2);
          v.echogenicity = 0.04;
          v.boundary_echo = 1.8;
          v.boundary_mm = 0.3;
          p.inclusions.push_back(v);
          have_vessel = true;
        }
      }
    }
  return p;
}

UltrasoundSimulator::UltrasoundSimulator(Phantom phantom, const UltrasoundSimOptions& options)
    : phantom_(std::move(phantom)), options_(options) {
  options_.validate();
  if (!phantom_.height_mm) throw InvalidArgument("phantom.height_mm", "no surface height function");
  const auto& pr = options_.probe;
  dl_ = std::min(pr.lateral_resolution_mm / 3.0, pr.footprint_width_mm / 32.0);
  da_ = std::min(pr.axial_resolution_mm / 2.4, pr.depth_mm / 32.0);
  nl_ = static_cast<int>(std::ceil(pr.footprint_width_mm / dl_));
  na_ = static_cast<int>(std::ceil(pr.depth_mm / da_));
  dl_ = pr.footprint_width_mm / nl_;
  da_ = pr.depth_mm / na_;
  // Two-way attenuation, the TGC share compensated: amplitude factor per depth.
  depth_gain_.resize(na_);
  const double db_per_mm = 2.0 * pr.attenuation_db_per_cm_mhz * pr.center_frequency_mhz / 10.0 * (1.0 - options_.tgc_fraction);
  for (int j = 0; j < na_; ++j) depth_gain_[j] = static_cast<float>(std::pow(10.0, -db_per_mm * (j + 0.5) * da_ / 20.0));
  for (std::size_t k = 0; k < phantom_.inclusions.size(); ++k) {
    const Inclusion& in = phantom_.inclusions[k];
    if (!(in.radii_mm.array() > 0).all() || !in.radii_mm.allFinite())
      throw InvalidArgument("phantom.inclusions[" + std::to_string(k) + "].radii_mm", "must be positive");
    if (!(in.echogenicity >= 0) || !(in.boundary_echo >= 0) || !(in.boundary_mm > 0))
      throw InvalidArgument("phantom.inclusions[" + std::to_string(k) + "]", "echogenicity/boundary must be >= 0");
    InclusionCache c;
    c.inv_rot_scaled = in.radii_mm.cwiseInverse().asDiagonal() * in.surface_from_inclusion.linear().transpose();
    c.centre = in.surface_from_inclusion.translation();
    c.bound_r = in.radii_mm.maxCoeff() + in.boundary_mm;
    c.echo = in.echogenicity;
    c.boundary_echo = in.boundary_echo;
    c.boundary_q = 0.5 * in.boundary_mm / in.radii_mm.minCoeff();
    incl_.push_back(c);
  }
  // Calibrate the mean parenchyma envelope on a patch of homogeneous tissue.
  Phantom flat;
  flat.height_mm = [](double, double) { return 1e9; };
  std::swap(flat, phantom_);
  auto saved = incl_;
  incl_.clear();
  cv::Mat iq;
  std::vector<int> start;
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
  pose.translation() = Eigen::Vector3d(123.4, -56.7, -10.0);
  pose.linear() = Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()).toRotationMatrix();
  field(pose, iq, start);
  std::swap(flat, phantom_);
  incl_ = saved;
  double sum = 0;
  int n = 0;
  for (int j = 0; j < na_; ++j) {
    const cv::Vec2f* row = iq.ptr<cv::Vec2f>(j);
    for (int i = 0; i < nl_; ++i) sum += std::hypot(row[i][0], row[i][1]) / depth_gain_[j], ++n;
  }
  env_ref_ = std::max(1e-9, sum / n);
}

// The blurred complex echo on the internal grid (rows: depth, columns: lateral).
void UltrasoundSimulator::field(const Eigen::Isometry3d& sft, cv::Mat& iq, std::vector<int>& tissue_start) const {
  const auto& pr = options_.probe;
  const double inv_lat = 1.0 / options_.scatterer_lattice_mm;
  const Eigen::Matrix3d r = sft.linear();
  const Eigen::Vector3d ex = r.col(0), ey = r.col(1), beam = r.col(2);
  const std::uint64_t seed = fmix64(options_.seed * 0x2545F4914F6CDD1DULL + 0x1234567);
  // Elevation slices: a Gaussian beam profile of FWHM elevation_thickness_mm, summed coherently.
  const int ne = options_.elevation_samples;
  const double sig_e = pr.elevation_thickness_mm * kFwhmToSigma;
  std::vector<double> eo(ne), ew(ne);
  for (int k = 0; k < ne; ++k) {
    eo[k] = ne == 1 ? 0.0 : 1.2 * sig_e * (-1.0 + 2.0 * k / (ne - 1));
    ew[k] = std::exp(-0.5 * (eo[k] / sig_e) * (eo[k] / sig_e));
  }
  iq.create(na_, nl_, CV_32FC2);
  iq.setTo(cv::Scalar::all(0));
  tissue_start.assign(nl_, na_);
  cv::Mat mult(na_, nl_, CV_32F, cv::Scalar(1.0f));
#ifdef MCSCAN_US_AVX2
  const bool use_avx2 = simd_level_ >= 1 && __builtin_cpu_supports("avx2");
  const bool use_avx512 = simd_level_ >= 2 && __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512dq") &&
                          __builtin_cpu_supports("avx512vl");
  std::vector<float> col_buf(2 * static_cast<std::size_t>(na_));
#endif
  const Eigen::Vector3d step = beam * da_;
  for (int i = 0; i < nl_; ++i) {
    const double u = -pr.footprint_width_mm / 2 + (i + 0.5) * dl_;
    const Eigen::Vector3d face = sft.translation() + ex * u;
    // Contact: the face point must be in (or within the tolerance above) the tissue.
    const double gap = face.z() - phantom_.height_mm(face.x(), face.y());
    if (gap > options_.contact_tolerance_mm) continue;
    const double d_start = gap > 0 ? gap / std::max(0.2, -beam.z()) : 0.0;
    const int j0 = std::min(na_, static_cast<int>(std::ceil(d_start / da_ - 0.5)));
    tissue_start[i] = j0;
    // Inclusions: test only the samples inside each bounding sphere.
    for (const InclusionCache& c : incl_) {
      const Eigen::Vector3d fc = face - c.centre;  // |fc + d beam| = r; sample j is at depth (j + 0.5) da
      const double bb = fc.dot(beam), cc = fc.squaredNorm() - c.bound_r * c.bound_r;
      const double disc = bb * bb - cc;
      if (disc <= 0) continue;
      const double s = std::sqrt(disc);
      const int ja = std::max(j0, static_cast<int>(std::floor((-bb - s) / da_ - 0.5)));
      const int jb = std::min(na_ - 1, static_cast<int>(std::ceil((-bb + s) / da_ - 0.5)));
      for (int j = ja; j <= jb; ++j) {
        const Eigen::Vector3d p = face + beam * ((j + 0.5) * da_) - c.centre;
        const double q = (c.inv_rot_scaled * p).norm();
        float& m = mult.at<float>(j, i);
        if (q < 1.0) m = static_cast<float>(c.echo);
        const double dq = std::abs(q - 1.0);
        if (dq < c.boundary_q) m += static_cast<float>(c.boundary_echo * (1.0 - dq / c.boundary_q));
      }
    }
#ifdef MCSCAN_US_AVX2
    if (use_avx2 && ne >= 4 && ne <= 8) {  // fewer slices leave most lanes idle: the scalar loop is as fast
      double g0[3][8], gs[3];
      float wk[8] = {};
      const Eigen::Vector3d gstep = step * inv_lat;
      for (int a = 0; a < 3; ++a) gs[a] = gstep[a];
      for (int k = 0; k < 8; ++k) {
        const Eigen::Vector3d g = (face + ey * eo[std::min(k, ne - 1)] + beam * ((j0 + 0.5) * da_)) * inv_lat;
        for (int a = 0; a < 3; ++a) g0[a][k] = g[a];
        if (k < ne) wk[k] = static_cast<float>(ew[k]);
      }
      column_slices_avx2(g0, gs, wk, ne, j0, na_, seed, use_avx512, col_buf.data());
      float* out = iq.ptr<float>(0) + 2 * i;
      const std::size_t stride = iq.step1();
      for (int j = j0; j < na_; ++j) {
        out[static_cast<std::size_t>(j) * stride] = col_buf[2 * static_cast<std::size_t>(j)];
        out[static_cast<std::size_t>(j) * stride + 1] = col_buf[2 * static_cast<std::size_t>(j) + 1];
      }
      continue;
    }
#endif
    for (int k = 0; k < ne; ++k) {
      Eigen::Vector3d g = (face + ey * eo[k] + beam * ((j0 + 0.5) * da_)) * inv_lat;
      const Eigen::Vector3d gstep = step * inv_lat;
      const float w = static_cast<float>(ew[k]);
      // Consecutive samples along the beam mostly stay in one lattice cell: keep its 8 nodes.
      std::int64_t cx = INT64_MIN, cy = 0, cz = 0;
      float* col = iq.ptr<float>(0) + 2 * i;
      const std::size_t row_stride = iq.step1();
      float nr[8] = {}, ni[8] = {};
      for (int j = j0; j < na_; ++j, g += gstep) {
        const double fx = std::floor(g.x()), fy = std::floor(g.y()), fz = std::floor(g.z());
        const auto x = static_cast<std::int64_t>(fx), y = static_cast<std::int64_t>(fy), z = static_cast<std::int64_t>(fz);
        if (x != cx || y != cy || z != cz) {
          for (int c = 0; c < 8; ++c) node(x + (c & 1), y + ((c >> 1) & 1), z + (c >> 2), seed, nr[c], ni[c]);
          cx = x, cy = y, cz = z;
        }
        const float tx = static_cast<float>(g.x() - fx), ty = static_cast<float>(g.y() - fy), tz = static_cast<float>(g.z() - fz);
        // Trilinear interpolation: the field is continuous in S, so the speckle moves with the tissue.
        const float a0 = nr[0] + tx * (nr[1] - nr[0]), a1 = nr[2] + tx * (nr[3] - nr[2]);
        const float a2 = nr[4] + tx * (nr[5] - nr[4]), a3 = nr[6] + tx * (nr[7] - nr[6]);
        const float b0 = ni[0] + tx * (ni[1] - ni[0]), b1 = ni[2] + tx * (ni[3] - ni[2]);
        const float b2 = ni[4] + tx * (ni[5] - ni[4]), b3 = ni[6] + tx * (ni[7] - ni[6]);
        const float ra = a0 + ty * (a1 - a0), rb = a2 + ty * (a3 - a2);
        const float ia = b0 + ty * (b1 - b0), ib = b2 + ty * (b3 - b2);
        float* v = col + static_cast<std::size_t>(j) * row_stride;
        v[0] += w * (ra + tz * (rb - ra));
        v[1] += w * (ia + tz * (ib - ia));
      }
    }
  }
  // Echogenicity, then the PSF (axial along rows, lateral along columns), then attenuation.
  for (int j = 0; j < na_; ++j) {
    cv::Vec2f* row = iq.ptr<cv::Vec2f>(j);
    const float* m = mult.ptr<float>(j);
    for (int i = 0; i < nl_; ++i) row[i] *= m[i];
  }
  const double sx = pr.lateral_resolution_mm * kFwhmToSigma / dl_, sy = pr.axial_resolution_mm * kFwhmToSigma / da_;
  const int kx = 2 * static_cast<int>(std::ceil(2.5 * sx)) + 1, ky = 2 * static_cast<int>(std::ceil(2.5 * sy)) + 1;
  cv::GaussianBlur(iq, iq, cv::Size(kx, ky), sx, sy, cv::BORDER_REPLICATE);
  for (int j = 0; j < na_; ++j) {
    cv::Vec2f* row = iq.ptr<cv::Vec2f>(j);
    for (int i = 0; i < nl_; ++i) row[i] *= depth_gain_[j];
  }
}

double UltrasoundSimulator::contact_fraction(const Eigen::Isometry3d& sft) const {
  const auto& pr = options_.probe;
  int n = 0;
  for (int i = 0; i < nl_; ++i) {
    const Eigen::Vector3d face = sft.translation() + sft.linear().col(0) * (-pr.footprint_width_mm / 2 + (i + 0.5) * dl_);
    if (face.z() - phantom_.height_mm(face.x(), face.y()) <= options_.contact_tolerance_mm) ++n;
  }
  return static_cast<double>(n) / nl_;
}

cv::Mat UltrasoundSimulator::render(const Eigen::Isometry3d& sft, std::uint64_t noise_seed) const {
  cv::Mat out;
  render(sft, out, noise_seed);
  return out;
}

void UltrasoundSimulator::render(const Eigen::Isometry3d& sft, cv::Mat& out, std::uint64_t noise_seed) const {
  if (!sft.matrix().allFinite()) throw InvalidArgument("surface_from_transducer", "non-finite pose");
  cv::Mat iq;
  std::vector<int> start;
  field(sft, iq, start);
  if (options_.noise_level > 0) {
    // Electronic noise: zero-mean, per-component std noise_level * env_ref / sqrt(2) (uniform
    // from a hash of frame and sample: cheap, and reproducible for a given noise_seed).
    const float amp = static_cast<float>(options_.noise_level * env_ref_ / std::sqrt(2.0) * std::sqrt(3.0));
    const std::uint64_t base = fmix64(noise_seed * 0x9E3779B97F4A7C15ULL + options_.seed + 77);
    constexpr float k = 1.0f / 2147483648.0f;
    for (int j = 0; j < iq.rows; ++j) {
      cv::Vec2f* row = iq.ptr<cv::Vec2f>(j);
      for (int i = 0; i < iq.cols; ++i) {
        const std::uint64_t h = fmix64(base + static_cast<std::uint64_t>(j) * 0x10001ULL * 65599ULL + static_cast<std::uint64_t>(i));
        row[i][0] += amp * static_cast<float>(static_cast<std::int32_t>(h & 0xffffffffu)) * k;
        row[i][1] += amp * static_cast<float>(static_cast<std::int32_t>(h >> 32)) * k;
      }
    }
  }
  // Envelope and log compression: the mean parenchyma maps to 60% of the grey range.
  const auto& pr = options_.probe;
  const float scale = static_cast<float>(255.0 * 20.0 / pr.dynamic_range_db);
  const float offset = static_cast<float>(255.0 * (0.6 + options_.gain_db / pr.dynamic_range_db));
  const float inv_ref = static_cast<float>(1.0 / env_ref_);
  cv::Mat e2(iq.size(), CV_32F);
  for (int j = 0; j < iq.rows; ++j) {
    const cv::Vec2f* row = iq.ptr<cv::Vec2f>(j);
    float* g = e2.ptr<float>(j);
    for (int i = 0; i < iq.cols; ++i)
      g[i] = (row[i][0] * row[i][0] + row[i][1] * row[i][1]) * inv_ref * inv_ref + 1e-12f;
  }
  cv::log(e2, e2);  // ln(envelope^2 / ref^2)
  cv::Mat grey;
  e2.convertTo(grey, CV_8U, scale * 0.5 / std::log(10.0), offset);
  cv::resize(grey, out, cv::Size(pr.width_px, pr.height_px), 0, 0, cv::INTER_LINEAR);
}

Eigen::Isometry3d transducer_on_surface(const Scene& scene, double x, double y, double yaw_rad, double press_mm) {
  const Eigen::Vector3d n = scene.surface_normal(x, y);
  Eigen::Vector3d xd = Eigen::Vector3d::UnitX() - Eigen::Vector3d::UnitX().dot(n) * n;
  if (xd.norm() < 1e-6) xd = Eigen::Vector3d::UnitY() - Eigen::Vector3d::UnitY().dot(n) * n;
  xd = Eigen::AngleAxisd(yaw_rad, n) * xd.normalized();
  const Eigen::Vector3d zd = -n, yd = zd.cross(xd);
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  t.linear().col(0) = xd;
  t.linear().col(1) = yd;
  t.linear().col(2) = zd;
  t.translation() = scene.surface_point(x, y) + zd * press_mm;
  return t;
}

}  // namespace mcscan::sim

// ---- tracked sequences ----


namespace mcscan::sim {

ProbeMode parse_probe_mode(const std::string& text) {
  if (text == "static") return ProbeMode::Static;
  if (text == "compensated") return ProbeMode::Compensated;
  throw InvalidArgument("mode", "expected static or compensated, got '" + text + "'");
}

std::string to_string(ProbeMode mode) { return mode == ProbeMode::Static ? "static" : "compensated"; }

void UltrasoundRecordingOptions::validate() const {
  scene.validate();
  us.validate();
  if (!(seconds > 0 && seconds <= 3600)) throw InvalidArgument("seconds", "must be in (0, 3600]");
  if (!(press_mm >= 0 && press_mm < 10)) throw InvalidArgument("press_mm", "must be in [0, 10)");
  if (!std::isfinite(yaw_rad)) throw InvalidArgument("yaw_rad", "must be finite");
  if (std::isnan(target_x_mm) != std::isnan(target_y_mm))
    throw InvalidArgument("target_x_mm/target_y_mm", "give both or neither");
}

namespace {

Eigen::Vector2d probe_target(const Scene& scene, const UltrasoundRecordingOptions& o) {
  if (!std::isnan(o.target_x_mm)) return {o.target_x_mm, o.target_y_mm};
  if (scene.tumours().empty()) return {0, 0};
  const Eigen::Vector3d c = scene.tumours().front().surface_from_tumour.translation();
  return {c.x(), c.y()};
}

ultrasound::Sequence layout_of(const Scene& scene, const UltrasoundRecordingOptions& o) {
  const ultrasound::LinearProbe& probe = o.us.probe;
  const Eigen::Vector2d xy = probe_target(scene, o);
  ultrasound::Sequence layout;
  layout.width = probe.width_px;
  layout.height = probe.height_px;
  layout.spacing_mm = Eigen::Vector3d(probe.spacing_u_mm(), probe.spacing_v_mm(), 1.0);
  layout.orientation = "MF";
  layout.image_type = "BRIGHTNESS";
  layout.header["BreathingModel"] = ultrasound::format_breathing_model(scene.truth());
  layout.header["SimScene"] = o.scene.scene_name();
  layout.header["SimProfile"] = std::to_string(o.scene.profile);
  layout.header["SimAxis"] = to_string(o.scene.axis);
  layout.header["SimMode"] = to_string(o.mode);
  layout.header["SimSeed"] = std::to_string(o.scene.seed);
  layout.header["SimProbe"] = probe.name;
  layout.header["SimTargetMm"] = std::to_string(xy.x()) + " " + std::to_string(xy.y());
  return layout;
}

}  // namespace

ultrasound::Sequence ultrasound_layout(const UltrasoundRecordingOptions& o) {
  o.validate();
  return layout_of(Scene(o.scene), o);
}

ultrasound::Sequence simulate_ultrasound(const UltrasoundRecordingOptions& o,
                                         const std::function<void(ultrasound::SequenceFrame&&)>& sink,
                                         const ProgressFn& progress) {
  o.validate();
  const Scene scene(o.scene);
  const Eigen::Vector2d xy = probe_target(scene, o);
  const double x = xy.x(), y = xy.y();
  const UltrasoundSimulator simulator(Phantom::from_scene(scene), o.us);
  const ultrasound::LinearProbe& probe = o.us.probe;
  const Eigen::Isometry3d surface_from_transducer0 = transducer_on_surface(scene, x, y, o.yaw_rad, o.press_mm);
  // Placed at exhale (offset 0): the pose of the tissue at rest.
  const Eigen::Isometry3d cam_from_transducer_rest = scene.cam_from_surface_ref() * surface_from_transducer0;
  const Eigen::Isometry3d transducer_from_marker = probe.marker_from_transducer.inverse();
  const Eigen::Matrix4d image_to_transducer = probe.transducer_from_us_image().matrix();

  const ultrasound::Sequence layout = layout_of(scene, o);

  const auto n = static_cast<std::size_t>(std::llround(o.seconds * o.scene.fps));
  for (std::size_t i = 0; i < n; ++i) {
    const double t = static_cast<double>(i);
    const Eigen::Isometry3d cam_from_surface = scene.cam_from_surface(t);
    Eigen::Isometry3d cam_from_transducer, surface_from_transducer;
    if (o.mode == ProbeMode::Compensated) {
      surface_from_transducer = surface_from_transducer0;
      cam_from_transducer = cam_from_surface * surface_from_transducer0;
    } else {
      cam_from_transducer = cam_from_transducer_rest;
      surface_from_transducer = cam_from_surface.inverse() * cam_from_transducer_rest;
    }
    ultrasound::SequenceFrame f;
    simulator.render(surface_from_transducer, f.image, i);
    f.timestamp_s = t / o.scene.fps;
    f.transforms["TransducerToCamera"].matrix = cam_from_transducer.matrix();
    f.transforms["MarkerToCamera"].matrix = (cam_from_transducer * transducer_from_marker).matrix();
    f.transforms["ImageToTransducer"].matrix = image_to_transducer;
    f.transforms["SurfaceToCamera"].matrix = cam_from_surface.matrix();
    f.transforms["TransducerToSurface"].matrix = surface_from_transducer.matrix();
    // PLUS/Slicer chain: Probe = transducer D, Reference = camera C (docs/ultrasound.md).
    ultrasound::add_slicer_chain(f, image_to_transducer, cam_from_transducer.matrix());
    char buf[64];
    std::snprintf(buf, sizeof buf, "%.6f", scene.offset_mm(t));
    f.fields["TissueOffset"] = buf;
    std::snprintf(buf, sizeof buf, "%.3f", simulator.contact_fraction(surface_from_transducer));
    f.fields["ContactFraction"] = buf;
    sink(std::move(f));
    report(progress, i + 1, n);
  }
  return layout;
}

}  // namespace mcscan::sim
