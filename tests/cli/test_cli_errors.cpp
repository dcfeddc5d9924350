// The CLI's one error path (README "Exit codes"), command by command: (arguments, exit code,
// message). Exit 2 = bad command line or missing input file, with the error and that option's
// one-line help (never the whole command list); 1 = the job failed; 3 = a poor result.
#include <sys/wait.h>

#include <cctype>
#include <fstream>
#include <sstream>

#include "mcscan_test.h"

namespace mcscan {
namespace {

using ::testing::HasSubstr;
using ::testing::Not;

struct Outcome {
  int code = -1;
  std::string out, err;
};

using test::slurp;

/// Runs `mcscan ARGS` in `cwd` (the repository root, so that the table can name its files).
Outcome run(const std::string& args, const test::TempDir& tmp) {
  const auto out = tmp / "stdout.txt", err = tmp / "stderr.txt";
  const std::string cmd = "cd '" + test::source_dir().string() + "' && '" + test::mcscan_bin() + "' " + args + " >'" +
                          out.string() + "' 2>'" + err.string() + "' </dev/null";
  const int status = std::system(cmd.c_str());
  Outcome r;
  r.code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  r.out = slurp(out);
  r.err = slurp(err);
  return r;
}

struct Case {
  std::string args;     // {tmp} is a scratch folder
  int code;             // expected exit code
  std::string message;  // in stderr
  std::string help;     // the option's help line in stderr ("" = none expected)
};

std::string expand(std::string s, const std::string& tmp) {
  for (std::size_t p; (p = s.find("{tmp}")) != std::string::npos;) s.replace(p, 5, tmp);
  return s;
}

const std::string kSeq = "tests/data/segmentation/phantom_crop.igs.mha";
const std::string kContours = "tests/data/segmentation/phantom_crop.contours.json";
const std::string kTrace = "datasets/breathing/201205101522-LAC-1-N-138-6.csv";
const std::string kImage = "/usr/share/visp-images-data/ViSP-images/calibration/grid36-01.pgm";
const std::string kNotSeq = "tests/data/plus/LICENSE";
const std::string kSpine = "tests/data/plus/SpinePhantomFreehand.igs.mha";
const std::string kPlusXml = "tests/data/plus/PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MAXI.xml";
const std::string kAloe = "/usr/share/doc/opencv-doc/examples/data/aloeL.jpg /usr/share/doc/opencv-doc/examples/data/aloeR.jpg";

// clang-format off
const Case kCases[] = {
    // the command level: the command list is the help here
    {"", 2, "A subcommand is required", "fit-motion"},
    {"bogus", 2, "unknown command 'bogus'", "fit-motion"},
    {"--log-level loud view " + kSeq, 2, "--log-level", ""},
    {"simulate", 2, "A subcommand is required", "ultrasound"},
    {"simulate wave --out {tmp}/r", 2, "A subcommand is required", "recording"},
    // simulate recording / ultrasound
    {"simulate recording", 2, "--out is required", "Output folder"},
    {"simulate recording --out {tmp}/r --seconds -1", 2, "--seconds", "Duration (s)"},
    {"simulate recording --out {tmp}/r --seconds 0", 2, "--seconds", "Duration (s)"},
    {"simulate recording --out {tmp}/r --seconds nan", 2, "finite", "Duration (s)"},
    {"simulate recording --out {tmp}/r --seconds inf", 2, "finite", "Duration (s)"},
    {"simulate recording --out {tmp}/r --seed -1", 2, "0..18446744073709551615", "Seed: texture"},
    {"simulate recording --out {tmp}/r --seed 1e20", 2, "0..18446744073709551615", "Seed: texture"},
    {"simulate recording --out {tmp}/r --seed 18446744073709551616", 2, "0..18446744073709551615", "Seed: texture"},
    {"simulate recording --out {tmp}/r --profile 4", 2, "--profile", "Motion profile"},
    {"simulate recording --out {tmp}/r --scene moon", 2, "moon", "Scene: phantom"},
    {"simulate recording --out {tmp}/r --noise -2", 2, "--noise", "Image noise"},
    {"simulate recording --out {tmp}/r --secnds 3", 2, "Did you mean --seconds?", "Duration (s)"},
    // an option whose options-struct field has another name (validate() names the field): its help all the same
    {"simulate recording --out {tmp}/r --noise 1e9", 2, "image_noise_sigma: must be in [0, 64]", "Image noise std"},
    {"simulate recording --out {tmp}/r --blur-samples 100", 2, "motion_blur_samples: must be in [2, 16]", "Renders averaged over the exposure"},
    {"simulate ultrasound --out {tmp}/u.mha --press 1e9", 2, "press_mm: must be in [0, 10)", "Transducer face"},
    {"simulate ultrasound --out {tmp}/u.png", 2, "expected .igs.mha", "Output sequence"},
    {"simulate ultrasound --out {tmp}/u.mha --probe {tmp}/nope.yaml", 2, "nope.yaml", "Probe YAML"},
    {"simulate ultrasound --out {tmp}/u.mha --probe " + kPlusXml, 1, "is XML (a PLUS device set?), not an mcscan probe YAML", ""},
    {"simulate ultrasound --out {tmp}/u.mha --press nan", 2, "finite", "Transducer face"},
    // fit-motion (3 = the fit did not converge is covered in tests/motion)
    {"fit-motion", 2, "give exactly one", "Stereo recording folder"},
    {"fit-motion {tmp}/no_such_recording", 2, "no_such_recording", "Stereo recording folder"},
    {"fit-motion --trace {tmp}/missing.csv", 2, "missing.csv", "displacement trace"},
    {"fit-motion --trace " + kTrace + " --n 9", 2, "--n", "Asymmetry degree"},
    {"fit-motion --trace " + kTrace + " --grid-step 0", 2, "--grid-step", "Grid spacing"},
    {"fit-motion --trace " + kTrace + " --grid-step -5", 2, "--grid-step", "Grid spacing"},
    {"fit-motion --trace " + kTrace + " --fb-threshold -1", 2, "--fb-threshold", "Forward-backward"},
    {"fit-motion --trace " + kTrace + " --fb-threshold nan", 2, "finite", "Forward-backward"},
    {"fit-motion --trace " + kTrace + " --jsn={tmp}/f.json", 2, "Did you mean --json?", "Write the result as JSON"},
    {"fit-motion --trace " + kNotSeq, 1, "LICENSE", ""},
    // evaluate
    {"evaluate", 2, "manifest is required", "Evaluation manifest"},
    {"evaluate {tmp}/none.yaml --out {tmp}/e", 2, "none.yaml", "Evaluation manifest"},
    {"evaluate evaluation/table1.yaml --out {tmp}/e --shard 2/2", 2, "--shard", "i/n: run only"},
    {"evaluate evaluation/table1.yaml --out {tmp}/e --jobs 0", 2, "--jobs", "in parallel"},
    {"evaluate " + kNotSeq + " --out {tmp}/e", 1, "LICENSE", ""},
    // compare
    {"compare {tmp}/none.stl --ct {tmp}/ct.stl", 2, "none.stl", "Reconstructed tumour mesh"},
    {"compare tests/data --ct {tmp}/ct.stl", 2, "directory", "Reconstructed tumour mesh"},
    {"compare {tmp}/tet.stl --ct {tmp}/tet.stl --voxel -1", 2, "--voxel", "Dice voxel size"},
    {"compare {tmp}/tet.stl --ct {tmp}/tet.stl --sample-spacing nan", 2, "finite", "Surface sampling"},
    {"compare {tmp}/bad.stl --ct {tmp}/tet.stl", 1, "bad.stl", ""},
    {"compare {tmp}/tet.stl --ct {tmp}/tet.stl --sample-spacing 1e-5", 2, "MCSCAN_MAX_SAMPLE_POINTS", ""},
    // segment
    {"segment {tmp}/none.mha --out {tmp}/c.json", 2, "none.mha", "Ultrasound sequence"},
    {"segment " + kSeq, 2, "--out is required", "Contours JSON to write"},
    {"segment " + kSeq + " --out {tmp}/c.json --seed 1", 2, "--seed", "Seed pixel"},
    {"segment " + kSeq + " --out {tmp}/c.json --seed -5,3", 2, "--seed", "Seed pixel"},
    {"segment " + kSeq + " --out {tmp}/c.json --method fancy", 2, "unknown method 'fancy'", "'sweep'"},
    {"segment " + kSeq + " --out {tmp}/c.json --median 100000", 2, "median_px: must be 0 (automatic) or odd", "Speckle median filter"},
    {"segment " + kSeq + " --out {tmp}/c.json --method sweep --seed-frame 99999", 2, "beyond the last frame", "sweep: frame of the seed"},
    {"segment " + kSeq + " --out {tmp}/c.json --method masks {tmp}/nowhere", 2, "nowhere", "'masks DIR'"},
    {"segment " + kNotSeq + " --out {tmp}/c.json", 1, "LICENSE", ""},
    {"segment {tmp}/blank.mha --out {tmp}/c.json --method auto --seed 30,20 --stop-after 5", 3, "stopped after 5 frames, none segmented", "leaks into the background"},
    {"segment {tmp}/blank.mha --out {tmp}/c.json --method sweep --seed 30,20", 3, "no frame segmented (nothing written)", "no inclusion at the seed"},
    // mesh
    {"mesh " + kSeq + " --contours {tmp}/none.json --out {tmp}/m.stl", 2, "none.json", "Contours JSON (mcscan segment"},
    {"mesh " + kSeq + " --contours " + kContours + " --out {tmp}/m.stl --points 2", 2, "--points", "Loft: points per contour"},
    {"mesh " + kSeq + " --contours " + kContours + " --out {tmp}/m.stl --alpha -1", 2, "--alpha", "Wrap: alpha"},
    {"mesh " + kSeq + " --contours " + kContours + " --out {tmp}/m.stl --max-time-gap 0", 2, "--max-time-gap", "Timestamp matching"},
    {"mesh " + kSeq + " --contours " + kContours + " --out {tmp}/m.stl --probe {tmp}/p.yaml", 2, "p.yaml", "Probe YAML"},
    {"mesh " + kSeq + " --contours " + kNotSeq + " --out {tmp}/m.stl", 1, "LICENSE", ""},
    {"mesh " + kSeq + " --contours {tmp}/frame35.json --out {tmp}/m.stl", 1, "\"frame\" must be an integer (got 3.5)", ""},
    // a transform name the pose sequence does not have: the option, the value and the names it has
    {"mesh " + kSpine + " --contours {tmp}/tri.json --pose-transform ProbeToTracker --reference NopeToTracker --out {tmp}/m.stl", 2,
     "--reference: no frame of " + kSpine + " has the transform 'NopeToTracker'; its transforms: ProbeToTracker, ReferenceToTracker, StylusToTracker", "Per-frame pose of a tracked reference"},
    {"mesh " + kSpine + " --contours {tmp}/tri.json --reference ReferenceToTracker --out {tmp}/m.stl", 2,
     "--pose-transform: no frame of " + kSpine + " has the transform 'MarkerToCamera'; its transforms: ProbeToTracker, ReferenceToTracker, StylusToTracker", "Per-frame cam_from_marker transform"},
    {"mesh " + kSpine + " --contours {tmp}/tri.json --pose-transform ProbeToTrackerTransform --out {tmp}/m.stl", 2,
     "(give it without the 'Transform' suffix: ProbeToTracker)", "Per-frame cam_from_marker transform"},
    // a probe that stood still while the tumour moved in the image: slices in one plane (it said "closed, volume -137.9")
    {"mesh {tmp}/still.igs.mha --contours {tmp}/moving.json --out {tmp}/m.stl", 1, "the probe did not sweep across the tumour", ""},
    // ncc
    {"ncc {tmp}/none.mha", 2, "none.mha", "Ultrasound sequence"},
    {"ncc " + kSeq + " --roi a,b,c,d", 2, "--roi", "Region x,y,w,h"},
    {"ncc " + kNotSeq, 1, "LICENSE", ""},
    {"ncc {tmp}/truncated.mha", 1, "truncated", ""},
    // track
    {"track " + kImage, 2, "--pattern is required", "Marker YAML"},
    {"track {tmp}/none.png --pattern markers/visp_grid36.yaml", 2, "none.png", "Images (8-bit"},
    {"track " + kImage + " --pattern {tmp}/nope.yaml", 2, "nope.yaml", "Marker YAML"},
    {"track " + kImage + " --pattern markers/visp_grid36.yaml --overlay {tmp}/tet.stl", 2, "is not a folder", "Folder for overlay PNGs"},
    // plan
    {"plan {tmp}/none --roi 1,2,3,4 --out {tmp}/p.json", 2, "none", "Stereo recording folder"},
    {"plan tests/data --roi 1,2 --out {tmp}/p.json", 2, "--roi", "Target region"},
    {"plan tests/data --roi 1,2,3,4 --out {tmp}/p.json --step 0", 2, "--step", "Waypoint spacing"},
    {"plan tests/data --roi 1,2,3,4 --out {tmp}/p.json", 1, "no recording.yaml", ""},
    // view
    {"view " + kSeq + " --frame 99999 --out {tmp}/f.png", 2, "--frame", "Frame index"},
    {"view " + kSeq + " --seed 3 --out {tmp}/f.png", 2, "--seed", "Draw this seed"},
    {"view " + kSeq + " --frame -1 --out {tmp}/f.png", 2, "--frame", "Frame index"},
    {"view " + kSeq + " --out {tmp}/f.txt", 2, "f.txt", "PNG to write"},
    {"view " + kNotSeq + " --out {tmp}/f.png", 1, "LICENSE", ""},
    // export-slicer
    {"export-slicer {tmp}/missing", 2, "missing", "Session folder"},
    {"export-slicer tests/data/plus --out {tmp}/s.mrml", 1, "holds no mesh", ""},
    // ROS bags: a file that says it is a bag and is not one
    {"fit-motion {tmp}/fake.bag", 1, "fake.bag", ""},
    {"segment {tmp}/fake.bag --out {tmp}/c.json", 1, "fake.bag", ""},
    // predict
    {"predict", 2, "--trace is required", "Displacement trace"},
    {"predict --trace {tmp}/none.csv", 2, "none.csv: cannot open trace file", "Displacement trace"},
    {"predict --trace " + kTrace + " --horizon 0.1,x", 2, "--horizon", "Prediction horizons"},
    {"predict --trace " + kTrace + " --n 9", 2, "--n", "Asymmetry degree"},
    {"predict --trace " + kTrace + " --learn-s -3", 2, "learn_s", "Learning window"},
    {"predict --trace " + kTrace + " --adaptive-cycles -1", 2, "adaptive_cycles_kept: must be > 0", "Window of the adaptive model"},
    {"predict --trace " + kNotSeq, 1, "LICENSE", ""},
    // calibrate hand-eye / probe-check (3 = a degenerate pose set, an implausible calibration: tests/calibration)
    {"calibrate", 2, "A subcommand is required", "probe-check"},
    {"calibrate hand-eye {tmp}/nodir", 2, "nodir", "Dataset folder"},
    {"calibrate hand-eye tests/data", 2, "poses.csv: cannot open", "Dataset folder"},
    {"calibrate hand-eye tests/data --max-poses -1", 2, "--max-poses", "Use only the first N pairs"},
    {"calibrate hand-eye tests/data --min-poses 2", 2, "min_poses", "Fewest pairs"},
    {"calibrate hand-eye tests/data --max-rms-px -1", 2, "max_reprojection_rms_px: must be > 0", "Largest acceptable reprojection RMS"},
    {"calibrate probe-check {tmp}/none.xml --sequence " + kSeq, 2, "none.xml", "PlusDeviceSet XML"},
    {"calibrate probe-check " + kPlusXml + " --sequence {tmp}/none.mha", 2, "none.mha", "Sequence metafile"},
    {"calibrate probe-check " + kPlusXml + " --sequence " + kSeq + " --to Transducer", 2, "(it has ImageToProbe", "Transform From"},
    {"calibrate probe-check " + kNotSeq + " --sequence " + kSeq, 1, "not a PlusDeviceSet XML", ""},
    // surface
    {"surface {tmp}/none --out {tmp}/s.ply", 2, "none: recording not found", "A stereo recording folder"},
    {"surface " + kAloe + " --out {tmp}/s.ply", 2, "--calibration: is required", "Stereo calibration (OpenCV"},
    {"surface " + kAloe + " --out {tmp}/s.ply --step 0", 2, "--step", "Keep every step-th pixel"},
    {"surface " + kAloe + " --out {tmp}/s.ply --calibration " + kNotSeq, 1, "LICENSE", ""},
    // reconstruct-volume
    {"reconstruct-volume {tmp}/none.mha --out {tmp}/v.mha", 2, "none.mha", "Tracked ultrasound sequence"},
    {"reconstruct-volume " + kSeq + " --out {tmp}/v.png", 2, "expected a .mha or .nrrd file", "Volume file"},
    {"reconstruct-volume " + kSeq + " --out {tmp}/v.mha --compounding median", 2, "--compounding", "mean, max or latest"},
    {"reconstruct-volume " + kSeq + " --out {tmp}/v.mha --spacing -1", 2, "--spacing", "Voxel size"},
    {"reconstruct-volume " + kSeq + " --out {tmp}/v.mha --stick-length 1000", 2, "stick_length_vox: must be in [1, 100]", "Hole filling: longest stick"},
    {"reconstruct-volume " + kSeq + " --out {tmp}/v.mha", 2, "connects Image to 'Reference'", "Output frame"},
    {"reconstruct-volume " + kNotSeq + " --out {tmp}/v.mha", 1, "LICENSE", ""},
    {"reconstruct-volume " + kSeq + " --model {tmp}/none.json --out {tmp}/v.mha", 2, "none.json", "Learned breathing model"},
    // segment-volume ({tmp}/flat.mha: a featureless 20^3 volume of 0.5 mm voxels at the origin)
    {"segment-volume {tmp}/none.mha --seed 1,1,1 --out {tmp}/t.stl", 2, "none.mha", "Volume (.mha/.nrrd)"},
    {"segment-volume {tmp}/flat.mha --out {tmp}/t.stl", 2, "give either --seed x,y,z (mm) or --seed-voxel", "Seed point x,y,z"},
    {"segment-volume {tmp}/flat.mha --seed 1,2 --out {tmp}/t.stl", 2, "--seed", "Seed point x,y,z"},
    {"segment-volume {tmp}/flat.mha --seed 30,1,1 --out {tmp}/t.stl", 2,
     "seed: (30.00, 1.00, 1.00) mm lies outside the volume, which spans x 0.00..9.50", "Seed point x,y,z"},
    {"segment-volume {tmp}/flat.mha --seed-voxel 3,3,99 --out {tmp}/t.stl", 2, "voxel (3, 3, 99) lies outside the 20 x 20 x 20 volume", ""},
    {"segment-volume {tmp}/flat.mha --seed 1,1,1 --polarity grey --out {tmp}/t.stl", 2, "--polarity", "auto, bright (hyperechoic) or dark"},
    {"segment-volume {tmp}/flat.mha --seed 1,1,1 --max-diameter -1 --out {tmp}/t.stl", 2, "max_diameter_mm: must be > 0", "Size bound"},
    {"segment-volume {tmp}/flat.mha --seed 1,1,1 --out {tmp}/t.stl", 3, "the region leaks: it reaches the border of the volume", ""},
    {"segment-volume " + kNotSeq + " --seed 1,1,1 --out {tmp}/t.stl", 1, "LICENSE", ""},
    // serve, simulate hand-eye
    {"serve", 2, "A subcommand is required", "sim-dvrk"},
    {"serve sim-dvrk --profile 5", 2, "--profile", "Motion profile 1, 2 or 3"},
    {"serve sim-dvrk --rate 10", 2, "measured_rate_hz: 100..2000 Hz", "measured_cp rate (Hz, 100-2000)"},
    {"serve sim-dvrk --duration -1", 2, "duration_s: >= 0", "Stop after this many seconds"},
    {"simulate hand-eye", 2, "--out is required", "Output folder (created; must be empty"},
    {"simulate hand-eye --out {tmp}/h --poses 0", 2, "poses: must be in 1..500", "Number of (image, measured_cp) pairs"},
    {"simulate hand-eye --out {tmp}/h --noise-px 50", 2, "noise_px", "Dot-centre noise"},
    {"simulate hand-eye --out {tmp}/h --probe {tmp}/nope.yaml", 2, "nope.yaml", "Probe YAML (marker_from_transducer)"},
    {"simulate hand-eye --out {tmp}/tet.stl", 2, "must be an empty folder or absent", "Output folder (created; must be empty"},
    // live (its options get the same checks)
    {"live --out {tmp}/s --seed -1", 2, "0..18446744073709551615", "Seed of the simulated world"},
    {"live --out {tmp}/s --seed 1e20", 2, "0..18446744073709551615", "Seed of the simulated world"},
    {"live --out {tmp}/s --profile 9", 2, "--profile", "Motion profile"},
    {"live --out {tmp}/s --blur 2", 2, "motion_blur: must be in [0, 1]", "Motion blur: exposure"},
    {"live --out {tmp}/s --robot dvrk", 2, "robot: unknown back-end 'dvrk' (this build has: sim", "Robot back-end: sim or crtk"},
    {"live --out {tmp}/s --config {tmp}/none.yaml", 2, "none.yaml", "Session YAML"},
    {"live --out {tmp}/tet.stl", 2, "exists and is not a folder", "Session folder"},
    {"live --out {tmp}/tet.stl/session", 2, "exists and is not a folder", "Session folder"},
    {"live --out {tmp}/s --config {tmp}/bad_tool.yaml", 1, "bad_tool.json", ""},
    // real back-ends: a capture device needs a calibration file; a replay brings its own (a bag's camera_info)
    {"live --out {tmp}/s --robot crtk --camera capture --ultrasound igtl --segmentation auto", 2,
     "a stereo calibration file is required with the 'capture' camera", "Stereo calibration (OpenCV file)"},
    {"live --out {tmp}/s --robot crtk --camera replay --replay tests/data --ultrasound igtl --segmentation auto", 2,
     "hand_eye: a hand-eye calibration file is required", "Hand-eye calibration"},
    // absurd safety limits in a session YAML: refused naming the file, the field and the range
    {"live --out {tmp}/s --config {tmp}/fast.yaml", 1, "fast.yaml: safety.max_linear_speed_mm_s: must be in (0.000000, 100.000000] mm/s (got 1000000000000", ""},
    {"live --out {tmp}/s --config {tmp}/watchdog.yaml", 1, "watchdog.yaml: safety.watchdog_s: must be in [0.001000, 1.000000] s (got 1000000000", ""},
    {"live --out {tmp}/s --config {tmp}/lost.yaml", 1, "lost.yaml: safety.max_lost_frames: must be in [0, 250] frames (got 2147483647)", ""},
    {"live --out {tmp}/s --config {tmp}/lookahead.yaml", 1, "lookahead.yaml: lookahead_frames: must be in [0.000000, 24.990000] frames", ""},
    {"live --out {tmp}/s --config {tmp}/unknown.yaml", 1, "unknown key 'safety.max_speed' (valid: max_linear_speed_mm_s", ""},
    {"live --out {tmp}/s --config {tmp}/unknown_scene.yaml", 1, "unknown key 'scene.profil' (valid: name, profile", ""},
    {"live --out {tmp}/s --config {tmp}/tiny_watchdog.yaml", 1, "tiny_watchdog.yaml: safety.watchdog_s: must be in [0.001000, 1.000000] s (got 1e-06", ""},
};
// clang-format on

class CliErrors : public ::testing::TestWithParam<Case> {};

TEST_P(CliErrors, ExitCodeAndMessage) {
  const test::TempDir tmp;
  // Fixtures the table names: a valid and a malformed mesh.
  std::ofstream(tmp / "tet.stl") << "solid t\n"
                                    "facet normal 0 0 -1\nouter loop\nvertex 0 0 0\nvertex 0 10 0\nvertex 10 0 0\nendloop\nendfacet\n"
                                    "facet normal 0 -1 0\nouter loop\nvertex 0 0 0\nvertex 10 0 0\nvertex 0 0 10\nendloop\nendfacet\n"
                                    "facet normal -1 0 0\nouter loop\nvertex 0 0 0\nvertex 0 0 10\nvertex 0 10 0\nendloop\nendfacet\n"
                                    "facet normal 1 1 1\nouter loop\nvertex 10 0 0\nvertex 0 10 0\nvertex 0 0 10\nendloop\nendfacet\n"
                                    "endsolid t\n";
  std::ofstream(tmp / "bad.stl") << "solid broken\nfacet normal 0 0 1\nouter loop\nvertex 0 0\n";
  // A contour whose frame is not an integer (it said "frame 3 appears twice"), a corrupt tool file
  // named by a session YAML, a sequence cut short.
  std::ofstream(tmp / "frame35.json") << "{\"format\": \"mcscan-contours\", \"version\": 1, \"frames\": ["
                                         "{\"frame\": 3, \"points_px\": [[10, 10], [20, 10], [15, 20]]},"
                                         "{\"frame\": 3.5, \"points_px\": [[10, 10], [20, 10], [15, 20]]}]}\n";
  std::ofstream(tmp / "tri.json") << "{\"format\": \"mcscan-contours\", \"version\": 1, \"frames\": ["
                                     "{\"frame\": 0, \"points_px\": [[10, 10], [20, 10], [15, 20]]},"
                                     "{\"frame\": 1, \"points_px\": [[10, 10], [20, 10], [15, 20]]}]}\n";
  std::ofstream(tmp / "bad_tool.json") << "{ /* broken\n";
  std::ofstream(tmp / "bad_tool.yaml") << "tool_file: " << (tmp / "bad_tool.json").string() << "\n";
  {
    std::ofstream f(tmp / "truncated.mha", std::ios::binary);
    f << "ObjectType = Image\nNDims = 3\nDimSize = 64 48 30\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n"
      << std::string(64 * 48 * 29 + 100, char(40));
  }
  {  // a featureless sequence: nothing to segment anywhere
    std::ofstream f(tmp / "blank.mha", std::ios::binary);
    f << "ObjectType = Image\nNDims = 3\nDimSize = 64 48 30\nElementType = MET_UCHAR\nElementSpacing = 0.2 0.2 1\n"
         "ElementDataFile = LOCAL\n"
      << std::string(64 * 48 * 30, char(40));
  }
  {  // a featureless volume: any seed's region fills it to its border
    std::ofstream f(tmp / "flat.mha", std::ios::binary);
    f << "ObjectType = Image\nNDims = 3\nDimSize = 20 20 20\nElementType = MET_UCHAR\nElementSpacing = 0.5 0.5 0.5\n"
         "Offset = 0 0 0\nElementDataFile = LOCAL\n"
      << std::string(20 * 20 * 20, char(100));
  }
  std::ofstream(tmp / "fake.bag") << "#ROSBAG V2.0\nnot a bag\n";
  std::ofstream(tmp / "fast.yaml") << "safety: {max_linear_speed_mm_s: 1e12}\n";
  std::ofstream(tmp / "watchdog.yaml") << "safety: {watchdog_s: 1e9}\n";
  std::ofstream(tmp / "lost.yaml") << "safety: {max_lost_frames: 2147483647}\n";
  std::ofstream(tmp / "lookahead.yaml") << "lookahead_frames: 1000\n";
  std::ofstream(tmp / "unknown.yaml") << "safety: {max_speed: 5}\n";
  std::ofstream(tmp / "unknown_scene.yaml") << "scene: {profil: 2}\n";
  std::ofstream(tmp / "tiny_watchdog.yaml") << "safety: {watchdog_s: 1e-6}\n";
  const Case& c = GetParam();
  if (c.args.find("still.igs.mha") != std::string::npos) {  // a static probe's sequence, contours moving 1.8 mm a step
    ASSERT_EQ(test::shell("'" + test::mcscan_bin() + "' simulate ultrasound --mode static --seconds 0.5 --out '" +
                          (tmp / "still.igs.mha").string() + "' >/dev/null 2>&1"),
              0);
    std::ofstream f(tmp / "moving.json");
    f << "{\"format\": \"mcscan-contours\", \"version\": 1, \"frames\": [";
    for (int k = 0; k < 3; ++k) {
      const int x = 280 + 30 * k;
      f << (k ? "," : "") << "{\"frame\": " << 5 * k << ", \"points_px\": [[" << x << ", 180], [" << x + 40 << ", 180], ["
        << x + 40 << ", 220], [" << x << ", 220]]}";
    }
    f << "]}\n";
  }
  const Outcome r = run(expand(c.args, tmp.path().string()), tmp);
  EXPECT_EQ(r.code, c.code) << "mcscan " << c.args << "\nstdout:\n" << r.out << "stderr:\n" << r.err;
  EXPECT_THAT(r.err, HasSubstr(expand(c.message, tmp.path().string()))) << "mcscan " << c.args;
  if (!c.help.empty()) {
    EXPECT_THAT(r.err, HasSubstr(c.help)) << "mcscan " << c.args;
  }
  if (c.code == 2 && c.args.find(' ') != std::string::npos && c.args.rfind("simulate wave", 0) != 0 &&
      c.args.rfind("--log-level", 0) != 0) {  // a command's error: its own help, not the list of commands
    EXPECT_THAT(r.err, Not(HasSubstr("Breathing motion (Eq. 1)"))) << "mcscan " << c.args;
  }
  EXPECT_THAT(r.err, Not(HasSubstr("unexpected error"))) << "mcscan " << c.args;
}

std::string case_name(const ::testing::TestParamInfo<Case>& info) {
  std::string n = std::to_string(info.index) + "_";
  for (char ch : info.param.args.substr(0, info.param.args.find(' ')))
    n += std::isalnum(static_cast<unsigned char>(ch)) ? ch : '_';
  return n;
}

INSTANTIATE_TEST_SUITE_P(Table, CliErrors, ::testing::ValuesIn(kCases), case_name);

}  // namespace
}  // namespace mcscan
