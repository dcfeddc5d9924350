#include "mcscan/stereo/lk_flow.h"

#include "lk_api.h"
#include "mcscan/io/module.h"

namespace mcscan::stereo {
namespace {
const detail::LkApi& lk() {  // loaded once (a failure throws again at the next call)
  static const auto* const table =
      static_cast<const detail::LkApi*>(io::load_module_entry(detail::kLkModule, detail::kLkModuleEnv, detail::kLkApiSymbol));
  return *table;
}
}  // namespace

void lk_flow(cv::InputArray prev, cv::InputArray next, cv::InputArray prev_pts, cv::InputOutputArray next_pts,
             cv::OutputArray status, cv::OutputArray err, cv::Size window, int max_level, cv::TermCriteria criteria,
             int flags, double min_eig_threshold) {
  lk().flow(prev, next, prev_pts, next_pts, status, err, window, max_level, criteria, flags, min_eig_threshold);
}

int lk_pyramid(cv::InputArray image, cv::OutputArrayOfArrays pyramid, cv::Size window, int max_level, bool derivatives) {
  return lk().pyramid(image, pyramid, window, max_level, derivatives);
}

}  // namespace mcscan::stereo
