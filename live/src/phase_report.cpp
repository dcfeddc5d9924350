// Report: NCC of the stabilisation against the exhale frame (§3, Fig. 4), and the metrics of the
// reconstruction against the CT mesh.
#include "mcscan/core/progress.h"
#include "mcscan/live/phases.h"
#include "mcscan/ultrasound/ncc.h"

namespace mcscan::live {

void report_ncc(SessionContext& ctx, const ScanRecord& scan) {
  if (scan.stabilise.empty()) return;
  ProgressBar bar("4/5 NCC of the stabilisation (" + std::to_string(scan.stabilise.size()) + " frames)");
  ultrasound::NccOptions no;
  no.reference = ultrasound::parse_reference("exhale");
  no.model = scan.final_model;
  // Streaming: one frame in memory at a time, whatever the length of the stabilisation.
  const ultrasound::NccResult r = ultrasound::compute_ncc((ctx.out / "stabilise.igs.mhd").string(), no);
  ctx.metrics.ncc_mean = r.summary.mean;
  ctx.metrics.ncc_min = r.summary.min;
  ctx.metrics.ncc_p05 = r.summary.p05;
  ctx.metrics.ncc_frames = r.summary.frames;
}

void report_reconstruction(SessionContext& ctx, const ReconstructResult& r) {
  SessionMetrics& m = ctx.metrics;
  m.mesh_method = r.method;
  if (r.loft) {
    m.loft_location_error_mm = r.loft->location_error_mm;
    if (r.loft->diameter_error_mm) m.loft_diameter_error_mm = *r.loft->diameter_error_mm;
  }
  if (r.wrap) {
    m.wrap_location_error_mm = r.wrap->location_error_mm;
    if (r.wrap->diameter_error_mm) m.wrap_diameter_error_mm = *r.wrap->diameter_error_mm;
  }
  const std::optional<reconstruction::CompareResult>& cr = r.method == "loft" ? r.loft : r.wrap;
  if (!cr) return;
  m.mesh_closed = cr->closed;
  m.location_error_mm = cr->location_error_mm;
  if (cr->diameter_error_mm) m.diameter_error_mm = *cr->diameter_error_mm;
  if (cr->diameter_mm) m.diameter_mm = *cr->diameter_mm;
  if (cr->ct_diameter_mm) m.ct_diameter_mm = *cr->ct_diameter_mm;
  m.hausdorff_mm = cr->hausdorff_mm;
  if (cr->dice) m.dice = *cr->dice;
}

}  // namespace mcscan::live
