// Causal breathing prediction against persistence and online linear AR (issue 13).
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <random>

#include "mcscan/core/error.h"
#include "mcscan/motion/predict.h"
#include "mcscan/motion/trace.h"
#include "mcscan_test.h"

using namespace mcscan;
using namespace mcscan::motion;

namespace {
const PredictorResult& by_name(const PredictionRun& r, const std::string& name) {
  for (const auto& p : r.predictors)
    if (p.name == name) return p;
  throw std::runtime_error("no predictor " + name);
}
}  // namespace

TEST(Predict, IsCausalAndScoresEveryPredictorOnTheSameSamples) {
  // Eq. (1) at 10 Hz whose period drifts 10 % over the trace: the learned model alone drifts out
  // of phase; every prediction may only use the past.
  std::vector<double> t;
  std::vector<Eigen::Vector3d> d;
  std::mt19937 rng(1);
  std::normal_distribution<double> g(0, 0.05);
  double phase = 0;
  for (int i = 0; i < 1200; ++i) {
    const double tau_s = 4.0 * (1 + 0.1 * i / 1200.0);
    phase += M_PI * 0.1 / tau_s;
    const double c = std::pow(std::cos(phase - 0.3), 4);
    t.push_back(0.1 * i);
    d.push_back(Eigen::Vector3d(0.3, 0.1, 1).normalized() * (-5 * c) + Eigen::Vector3d(g(rng), g(rng), g(rng)));
  }
  PredictSettings s;
  const PredictionRun r = predict_motion(t, d, 10.0, s);
  ASSERT_TRUE(r.learned.fit.converged) << r.learned.fit.message;
  EXPECT_NEAR(r.learned.fit.model.tau_s(), 4.1, 0.15);
  EXPECT_GE(r.learn_samples, 150u);
  EXPECT_LE(r.learn_samples, 151u);
  ASSERT_EQ(r.predictors.size(), 6u);
  for (std::size_t k = 0; k < s.horizons_s.size(); ++k) {
    const std::size_t n = r.predictors[0].errors[k].samples;
    EXPECT_GT(n, 900u);
    for (const auto& p : r.predictors) {
      EXPECT_EQ(p.errors[k].samples, n) << p.name;
      for (std::size_t i = 0; i < r.learn_samples; ++i) ASSERT_TRUE(std::isnan(p.predictions[k][i])) << "no prediction while learning";
    }
    // Persistence is exactly the last sample.
    EXPECT_DOUBLE_EQ(by_name(r, "persistence").predictions[k][500], r.z_mm[500]);
    const double pers = by_name(r, "persistence").errors[k].rmse_mm, ar = by_name(r, "ar").errors[k].rmse_mm;
    const double ad = by_name(r, "eq1-adaptive").errors[k].rmse_mm, co = by_name(r, "combined").errors[k].rmse_mm;
    EXPECT_LT(ad, pers) << "h " << s.horizons_s[k];
    EXPECT_LT(ad, ar) << "h " << s.horizons_s[k];
    EXPECT_LT(co, pers) << "h " << s.horizons_s[k];
    EXPECT_LT(co, ar) << "h " << s.horizons_s[k];
  }
  // Causality: changing the future does not change a past prediction.
  std::vector<Eigen::Vector3d> d2 = d;
  for (std::size_t i = 700; i < d2.size(); ++i) d2[i] += Eigen::Vector3d(3, -2, 4);
  const PredictionRun r2 = predict_motion(t, d2, 10.0, s);
  for (std::size_t p = 0; p < r.predictors.size(); ++p)
    for (std::size_t i = r.learn_samples; i + 6 < 700; i += 37)  // predictions for times before sample 700
      EXPECT_DOUBLE_EQ(r.predictors[p].predictions[0][i], r2.predictors[p].predictions[0][i]) << r.predictors[p].name << " " << i;
}

TEST(Predict, OnRealBreathingCombinedBeatsPersistenceAndLinearArAtEveryHorizon) {
  // The figure that matters for compensation, on the two real ExtMarker traces (docs/motion.md).
  // Measured (RMSE at 0.1 / 0.2 / 0.5 s): LAC-138 combined 0.173 / 0.311 / 0.855 mm vs AR
  // 0.188 / 0.350 / 1.008; UAC-320 0.196 / 0.351 / 0.945 vs 0.226 / 0.430 / 1.274. Asserted with a
  // 3 % margin below the AR.
  for (const char* f : {"201205101522-LAC-1-N-138-6.csv", "201205181211-UAC-1-N-320-6.csv"}) {
    const DisplacementTrace tr = read_trace(test::shared(std::string("data/breathing/") + f).string());
    const PredictionRun r = predict_motion(tr.t_s, tr.d_mm, tr.fps);
    ASSERT_TRUE(r.learned.fit.converged) << f << ": " << r.learned.fit.message;
    for (std::size_t k = 0; k < 3; ++k) {
      const double pers = by_name(r, "persistence").errors[k].rmse_mm, ar = by_name(r, "ar").errors[k].rmse_mm;
      const double ses = by_name(r, "eq1-session").errors[k].rmse_mm, ad = by_name(r, "eq1-adaptive").errors[k].rmse_mm;
      const double knn = by_name(r, "knn").errors[k].rmse_mm, co = by_name(r, "combined").errors[k].rmse_mm;
      std::cout << f << " h " << r.predictors[0].errors[k].horizon_s << " s: persistence " << pers << ", ar " << ar
                << ", eq1-session " << ses << ", eq1-adaptive " << ad << ", knn " << knn << ", combined " << co << " mm RMSE\n";
      EXPECT_LT(ad, 0.5 * pers) << f << " h " << k;
      EXPECT_LT(co, 0.4 * pers) << f << " h " << k;
      EXPECT_LT(co, 0.97 * ar) << f << " h " << k;
      EXPECT_EQ(by_name(r, "combined").errors[k].samples, by_name(r, "ar").errors[k].samples) << "the same samples scored";
    }
  }
}

TEST(Predict, BadSettingsAndShortTracesAreClearErrors) {
  std::vector<double> t;
  std::vector<Eigen::Vector3d> d;
  for (int i = 0; i < 200; ++i) t.push_back(0.1 * i), d.emplace_back(std::sin(0.3 * i), 0, 0);
  PredictSettings s;
  s.learn_s = 30;  // longer than the trace
  try {
    predict_motion(t, d, 10, s);
    FAIL();
  } catch (const InvalidArgument& e) {
    EXPECT_EQ(e.field(), "learn_s");
  }
  s = PredictSettings{};
  s.horizons_s = {0.1, -0.2};
  EXPECT_THROW(predict_motion(t, d, 10, s), InvalidArgument);
  s = PredictSettings{};
  s.ar_order = 0;
  EXPECT_THROW(predict_motion(t, d, 10, s), InvalidArgument);
  s = PredictSettings{};
  s.knn_neighbours = 0;
  try {
    predict_motion(t, d, 10, s);
    FAIL();
  } catch (const InvalidArgument& e) {
    EXPECT_EQ(e.field(), "knn_neighbours");
  }
}

namespace {
int run(const std::string& args, const test::TempDir& dir, std::string* out = nullptr) {
  const auto o = dir / "out.txt";
  const int rc = std::system((test::mcscan_bin() + " " + args + " >" + o.string() + " 2>&1").c_str());
  if (out) {
    std::ifstream in(o);
    *out = std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  }
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
}
}  // namespace

TEST(PredictCli, RealTraceJsonCsvPlotAndBadInput) {
  test::TempDir dir;
  const auto trace = test::shared("data/breathing/201205101522-LAC-1-N-138-6.csv").string();
  std::string out;
  ASSERT_EQ(run("predict --trace " + trace + " --json " + (dir / "p.json").string() + " --csv " + (dir / "p.csv").string() +
                    " --plot " + (dir / "p.png").string(),
                dir, &out),
            0)
      << out;
  EXPECT_THAT(out, ::testing::HasSubstr("eq1-adaptive"));
  std::ifstream jin(dir / "p.json");
  const auto j = nlohmann::json::parse(jin);
  ASSERT_EQ(j["predictors"].size(), 6u);
  EXPECT_EQ(j["horizons_s"].size(), 3u);
  for (const auto& p : j["predictors"]) {
    ASSERT_EQ(p["errors"].size(), 3u);
    for (const auto& e : p["errors"]) {
      EXPECT_GT(e["rmse_mm"].get<double>(), 0.0);
      EXPECT_GE(e["max_mm"].get<double>(), e["rmse_mm"].get<double>());
    }
  }
  EXPECT_TRUE(j["model"]["converged"].get<bool>());
  EXPECT_FALSE(cv::imread((dir / "p.png").string()).empty());
  std::ifstream cin(dir / "p.csv");
  std::string header;
  std::getline(cin, header);
  EXPECT_THAT(header, ::testing::HasSubstr("t_s,z_mm,persistence_0.1s"));
  EXPECT_THAT(header, ::testing::HasSubstr("eq1-adaptive_0.5s"));
  EXPECT_THAT(header, ::testing::HasSubstr("combined_0.5s"));
  EXPECT_EQ(run("predict --trace " + trace + " --plot " + (dir / "q.png").string() + " --plot-predictor nope", dir, &out), 2);
  EXPECT_THAT(out, ::testing::HasSubstr("combined"));
  EXPECT_NE(run("predict --trace " + trace + " --horizon 0.1,x", dir, &out), 0);
  EXPECT_THAT(out, ::testing::HasSubstr("--horizon"));
  EXPECT_EQ(run("predict --trace " + trace + " --learn-s 500", dir, &out), 2);  // a bad value: bad input
  EXPECT_THAT(out, ::testing::HasSubstr("learn_s"));
  EXPECT_EQ(run("predict --trace " + (dir / "missing.csv").string(), dir, &out), 2);
  EXPECT_THAT(out, ::testing::HasSubstr("missing.csv"));
}
